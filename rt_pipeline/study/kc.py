"""The workstation's camera matrix: the configured one, or re-estimated as the thesis did (Section 2.3, Eq. 2-15).

``camera.K_c_source`` chooses it:

- ``reestimated`` (default): a calibration run, then the least-squares fit of Eq. 2-15. The calibration run is
  the thesis's: Experiment I set 1 (a static point seen by a camera moving at constant velocities), lockstep,
  seed ``CALIBRATION_SEED``, with the run's own hardware (its ``camera``, ``lab`` and ``tracker`` sections: the
  camera and its mount are what is calibrated). The fit pairs the tracked pixels with the normalised
  coordinates of the target from the robots' encoders and the nominal camera mount (what a lab can measure,
  ``study.calibration_run``), so it absorbs the mount error as the thesis's optimised Kc does. The result is
  "used for the entire experiments": cached on disk under a key of the calibration config (without the
  workstation's ``K_c``, which the fit does not use) and of the code, and shared by every run of that hardware.
- ``configured``: ``camera.K_c`` as written (a camera calibration of the user's own, ``rtp calibrate``).

Only the emulated camera can be calibrated by an emulated run: with another camera source (a real camera, a
video, an external camera device) ``reestimated`` takes the configured ``K_c`` and says so (``KcChoice.note``).

Cache: ``$RTP_CACHE_DIR/kc/KEY.json`` (default ``~/.cache/rt_pipeline``; ``rt.cache``), one JSON file per key,
written atomically; a file that cannot be read or written is recomputed, never an error.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from rt_pipeline.errors import UserError
from rt_pipeline.experiment.config import ExperimentConfig, load_config
from rt_pipeline.launch.lockstep import run_lockstep
from rt_pipeline.rt import cache
from rt_pipeline.study.analysis import kc_text
from rt_pipeline.study.calibration_run import calibrate_recording, emulated_camera

#: the thesis's calibration data: Set 1 of Experiment I (Section 5.1), at this seed
CALIBRATION_SET = "exp1_set1"
CALIBRATION_SEED = 0
CACHE_ENV = cache.CACHE_ENV
_MEMO: dict[str, KcChoice] = {}


@dataclass(frozen=True)
class KcChoice:
    """The Kc a run's workstation uses, and where it came from.

    ``residual_px``: the fit's pixel residual RMS (per point); ``points``: correspondences it used;
    ``calibration``: the calibration run, in words; ``note``: why ``reestimated`` fell back to the configured
    Kc ("" otherwise)."""

    source: str  # "reestimated" or "configured"
    K_c: tuple[tuple[float, ...], ...]
    residual_px: float | None = None
    points: int = 0
    calibration: str = ""
    cached: bool = False
    note: str = ""

    def text(self) -> str:
        """One line for the run's report (``study.analysis.kc_text``)."""
        return kc_text(self.to_dict())

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def calibration_config(cfg: ExperimentConfig) -> ExperimentConfig:
    """The calibration run for ``cfg``'s hardware: ``CALIBRATION_SET`` with ``cfg``'s camera, lab and tracker,
    the configured Kc in the workstation (the fit uses only the tracked pixels and the encoders)."""
    base = load_config(CALIBRATION_SET)
    camera = dataclasses.replace(cfg.camera, K_c_source="configured")
    return dataclasses.replace(base, camera=camera, lab=cfg.lab, tracker=cfg.tracker)


def cache_key(calibration: ExperimentConfig) -> str:
    """The key (``rt.cache.key``) of the calibration config (less the workstation's K_c) and of the code."""
    d = calibration.to_dict()
    d["camera"].pop("K_c", None)
    return cache.key(d)


def cache_dir() -> Path:
    return cache.root() / "kc"


def resolve_kc(cfg: ExperimentConfig, announce: Callable[[str], None] | None = None
               ) -> tuple[ExperimentConfig, KcChoice]:
    """``cfg`` with the workstation's Kc in ``camera.K_c``, and the choice. ``reestimated`` runs the calibration
    run once per hardware and code (then cached, in memory and on disk; ``announce`` gets a line before a
    calibration run starts); ``K_c_source`` stays as configured, so resolving a resolved config gives the same
    Kc. Runs take the resolved config and the choice (``run_lockstep(..., kc=choice.to_dict())``)."""
    if cfg.camera.K_c_source == "configured":
        return cfg, KcChoice("configured", cfg.camera.K_c)
    if not emulated_camera(cfg):
        return cfg, KcChoice("configured", cfg.camera.K_c, note="camera.K_c_source = reestimated needs the emulated "
                             "camera; calibrate this camera with rtp calibrate and set camera.K_c")
    calibration = calibration_config(cfg)
    key = cache_key(calibration)
    choice = _MEMO.get(key) or _read_cache(key)
    if choice is None:
        if announce is not None:
            announce("calibrating the camera (once for this camera, lab and code): a calibration run "
                     f"({CALIBRATION_SET}), then Eq. 2-15")
        choice = _calibrate(calibration)
        _write_cache(key, choice)
    _MEMO[key] = choice
    return dataclasses.replace(cfg, camera=dataclasses.replace(cfg.camera, K_c=choice.K_c)), choice


def _calibrate(calibration: ExperimentConfig) -> KcChoice:
    """The calibration run, analysed from memory (no file), and the fit of Eq. 2-15 to its encoders."""
    try:
        rec = run_lockstep(calibration, seed=CALIBRATION_SEED, notices=False, in_memory=True).recording
        result, found = calibrate_recording(rec, points="encoders")
    except UserError as exc:
        raise UserError(f"camera.K_c_source = reestimated: the calibration run ({CALIBRATION_SET} with this "
                        f"config's camera, lab and tracker) gave no Kc: {exc}; set camera.K_c_source = "
                        "\"configured\" to use camera.K_c") from None
    K = tuple(tuple(float(v) for v in row) for row in result.K_c)
    where = f"a calibration run ({CALIBRATION_SET}, seed {CALIBRATION_SEED}, {found.tracked} tracked frames)"
    return KcChoice("reestimated", K, float(result.residual_rms_px), int(result.n), where)


def _read_cache(key: str) -> KcChoice | None:
    d = cache.read_json("kc", key)
    try:
        d["K_c"] = tuple(tuple(float(v) for v in row) for row in d["K_c"])
        return dataclasses.replace(KcChoice(**d), cached=True)
    except (ValueError, TypeError, KeyError):
        return None


def _write_cache(key: str, choice: KcChoice) -> None:
    cache.write_json("kc", key, choice.to_dict())
