"""The emulated lab end to end: real plants under PID and RISE, and their ground truth agrees with the
closed-form relative motion the workstation's synthetic runs use, for the same config."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hw_emulators.lab import EmulatedLab
from rt_pipeline.core.model import synthetic as syn
from rt_pipeline.experiment.config import load_config
from rt_pipeline.launch.closed_form import make_camera, make_point


@pytest.mark.parametrize("name", ["exp1_set3", "exp2_set1", "exp2_set3"])
def test_ground_truth_matches_the_closed_form_motion(name: str) -> None:
    cfg = load_config(name)
    perfect_mount = dataclasses.replace(cfg.lab, mount_error_rpy_rad=(0.0, 0.0, 0.0),
                                        mount_error_offset_m=(0.0, 0.0, 0.0))
    lab = EmulatedLab(dataclasses.replace(cfg, lab=perfect_mount).to_dict())
    times, target, twist = [], [], []

    def record(t: float) -> None:
        k = round(t * 1000)
        if 0 <= k <= round(cfg.experiment.duration_s * 1000) and k % 100 == 0:
            r, v_c, w_c, _ = lab.ground_truth()
            times.append(t + lab.options.dt)  # the state after the tick
            target.append(r)
            twist.append((*v_c, *w_c))

    lab.run_until(cfg.experiment.duration_s, record)
    truth = syn.sample(make_camera(cfg), make_point(cfg), np.array(times))
    assert np.max(np.abs(np.array(target) - truth.r)) < 1e-3  # within a millimetre, over the whole run
    twist_error = np.array(twist) - truth.u  # the plant's instantaneous twist carries the PID's 1 kHz jitter
    assert np.all(np.sqrt(np.mean(twist_error**2, axis=0)) < 5e-3) and np.max(np.abs(twist_error)) < 0.03
    assert lab.puma.tracking_error_max < 1e-3
    if lab.two_link is not None:
        assert lab.two_link.tracking_error_max < 1e-3
        # the marker really moves in the camera frame (not a static target in disguise)
        assert np.ptp(np.array(target)[:, 0]) > 0.05


def test_a_static_target_stays_put_in_the_world() -> None:
    cfg = load_config("exp1_set1")
    lab = EmulatedLab(dataclasses.asdict(cfg))
    assert lab.two_link is None
    lab.run_until(0.5)
    position, velocity = lab.target_world()
    assert position == lab.layout.target_start and velocity == (0.0, 0.0, 0.0)
    r, _, _, v_p = lab.ground_truth()
    assert r[2] == pytest.approx(cfg.scene.camera_height_m, abs=0.02)
    assert v_p == pytest.approx((0.0, 0.0, 0.0))


def test_the_mount_error_separates_the_lab_truth_from_the_exact_one() -> None:
    cfg = load_config("exp1_set1")
    lab = EmulatedLab(cfg.to_dict())
    lab.run_until(0.0)
    lab_truth, exact = np.array(lab.ground_truth()[0]), np.array(lab.ground_truth(exact=True)[0])
    rpy, offset = np.array(cfg.lab.mount_error_rpy_rad), np.array(cfg.lab.mount_error_offset_m)
    expected = np.linalg.norm(rpy[:2]) * cfg.scene.camera_height_m + np.linalg.norm(offset)  # small-angle size
    gap = np.linalg.norm(lab_truth - exact)
    assert 0.3 * expected < gap < 2.0 * expected


def test_the_lab_is_laid_out_once_for_every_device_of_a_process() -> None:
    from hw_emulators.devices.camera import CameraDevice
    from hw_emulators.devices.two_link import TwoLinkDevice
    from hw_emulators.lab import LabSetup
    from hw_emulators.models.two_link import end_effector_position
    from rt_pipeline.rt.lockstep import MemoryBus

    config = load_config("exp2_set1").to_dict()
    cache: dict = {}
    setup = LabSetup.from_config(config, cache)
    assert LabSetup.from_config(config, cache) is setup  # built once per process
    assert LabSetup.from_config(config) is not setup  # without a cache: built afresh
    arm, camera = TwoLinkDevice(config, MemoryBus(), cache), CameraDevice(config, MemoryBus(), cache=cache)
    assert arm.layout is setup.layout and camera.arm_params is setup.two_link
    # the arm's base faces the target's start: at q = 0 its tip lies on the line from the base to the start
    base, start = np.array(setup.layout.two_link_base), np.array(setup.layout.target_start)
    tip = np.array(end_effector_position((0.0, 0.0), setup.two_link))
    direction = (start - base)[:2] / np.linalg.norm((start - base)[:2])
    assert (tip - base)[:2] / np.linalg.norm((tip - base)[:2]) == pytest.approx(direction)
    static = load_config("exp1_set1").to_dict()
    assert LabSetup.from_config(static).two_link is None  # a target fixed to the table: no arm
