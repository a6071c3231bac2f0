"""What the devices keep on disk between processes (``rt_pipeline.io.cache``): the camera's motion plan and the
table's texture are the ones made fresh, and a texture of the wrong shape is refused by the renderer."""

from __future__ import annotations

import numpy as np
import pytest

import hw_emulators.devices.camera as camera_device
import hw_emulators.devices.puma as puma_device
from hw_emulators.scene.renderer import SceneModel, SceneRenderer, table_texture
from rt_pipeline.experiment.config import load_config
from rt_pipeline.rt import cache
from rt_pipeline.rt.lockstep import MemoryBus


@pytest.fixture
def folder(tmp_path, monkeypatch):
    monkeypatch.setenv(cache.CACHE_ENV, str(tmp_path))
    return tmp_path


class _Serial:
    def send(self, sample) -> None:
        pass


def test_the_kept_plan_is_the_planned_one(folder, monkeypatch) -> None:
    config = load_config("exp2_set1").to_dict()
    planned = puma_device.PumaDevice(config, MemoryBus(), _Serial()).station.plan
    assert len(list((folder / "plan").glob("*.pickle"))) == 1

    def no_planning(*args, **kwargs):
        raise AssertionError("planned again")

    monkeypatch.setattr(puma_device, "plan_camera_motion", no_planning)
    kept = puma_device.PumaDevice(config, MemoryBus(), _Serial()).station.plan
    for name in ("t", "q", "qd", "qdd"):
        np.testing.assert_array_equal(getattr(kept, name), getattr(planned, name))
    other = load_config("exp1_set2").to_dict()  # another motion: another key, planned
    with pytest.raises(AssertionError, match="planned again"):
        puma_device.PumaDevice(other, MemoryBus(), _Serial())


def test_the_kept_texture_is_the_made_one_and_renders_the_same_frame(folder, monkeypatch) -> None:
    config = load_config("exp1_set1").to_dict()
    fresh = camera_device.CameraDevice(config, MemoryBus())
    monkeypatch.setattr(camera_device, "table_texture", lambda scene: pytest.fail("made again"))
    kept = camera_device.CameraDevice(config, MemoryBus())
    pose = np.asarray(fresh._start_pose)
    a = fresh.renderer.render(0, pose, fresh.static_marker, None, seq=3).image
    b = kept.renderer.render(0, pose, kept.static_marker, None, seq=3).image
    np.testing.assert_array_equal(a, b)


def test_a_texture_of_another_scene_is_refused() -> None:
    scene = SceneModel()
    with pytest.raises(ValueError, match="table_texture"):
        SceneRenderer(np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]]), scene=scene,
                      table_texture=table_texture(scene)[:-1])
