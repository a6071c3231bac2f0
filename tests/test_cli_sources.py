"""``rtp run`` checks a camera source that is not the bus before any process starts: a folder of frames of the
wrong size is one line naming the URL and the config keys, exit status 2."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from rt_pipeline.cli import main
from rt_pipeline.experiment.config import CONFIG_DIR


def test_a_source_of_the_wrong_size_is_refused_before_the_run(tmp_path: Path, capsys) -> None:
    folder = tmp_path / "small"
    folder.mkdir()
    for k in range(3):
        cv2.imwrite(str(folder / f"{k:03d}.png"), np.full((240, 320), 100, np.uint8))
    config = tmp_path / "small.toml"
    config.write_text(f'base = "{CONFIG_DIR / "exp2_set1.toml"}"\n[devices]\ncamera = "external"\n'
                      f'[camera]\nsource_url = "folder:{folder}"\n')
    assert main(["run", str(config), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert "320" in err[0] and "240" in err[0] and "camera.width_px" in err[0] and str(folder) in err[0]
    assert not (tmp_path / "out" / "exp2_set1_realtime_seed0").exists()  # nothing was launched
