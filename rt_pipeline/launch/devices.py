"""Which program plays each lab device: a module named in the config (``[devices]``), imported by name only.

``rt_pipeline`` has no code dependency on ``hw_emulators``: the emulators are the default modules, and a device
marked "external" (real hardware, or an emulator on another host) publishes on the bus itself. A device module
offers ``lockstep_component(config, bus, serial_link, seed=..., cache=...)`` for lockstep runs, ``warm_up()``
(optional) and a ``main`` for ``python -m MODULE --config ... --connect ...`` in real time.
"""

from __future__ import annotations

import importlib
from types import ModuleType

from rt_pipeline.errors import ConfigError
from rt_pipeline.experiment.config import ExperimentConfig

DEVICE_ORDER = ("puma", "two_link", "camera")


def device_module(cfg: ExperimentConfig, device: str) -> ModuleType | None:
    """The module that plays ``device`` (one of ``DEVICE_ORDER``), or None when it is "external"."""
    name = getattr(cfg.devices, device)
    if name == "external":
        return None
    try:
        return importlib.import_module(name)
    except ImportError as exc:
        raise ConfigError(cfg.source, f"devices.{device}", f"cannot import {name!r} ({exc})") from None
