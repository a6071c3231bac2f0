"""The run figure drawn by a worker process started ahead (``FigureWorker``) is the figure drawn in process."""

from __future__ import annotations

import dataclasses

from rt_pipeline.experiment.config import load_config
from rt_pipeline.launch.lockstep import run_lockstep
from rt_pipeline.study.analysis import analyse
from rt_pipeline.study.figures import FigureWorker, plot_recording


def test_the_worker_draws_the_same_figure_as_the_process(tmp_path) -> None:
    cfg = load_config("exp1_set4")
    cfg = dataclasses.replace(cfg, experiment=dataclasses.replace(cfg.experiment, duration_s=2.0))
    with FigureWorker() as worker:  # started before the run, as rtp run does
        analysis = analyse(run_lockstep(cfg, seed=2, notices=False, in_memory=True).recording)
        drawn = worker.plot(analysis, tmp_path / "worker.png")
    here = plot_recording(analysis, tmp_path / "here.png")
    assert drawn == tmp_path / "worker.png"
    data = drawn.read_bytes()
    assert data.startswith(b"\x89PNG\r\n\x1a\n") and len(data) > 20_000
    assert data == here.read_bytes()


def test_a_closed_worker_draws_in_process(tmp_path) -> None:
    cfg = load_config("exp1_set1")
    cfg = dataclasses.replace(cfg, experiment=dataclasses.replace(cfg.experiment, duration_s=1.0))
    analysis = analyse(run_lockstep(cfg, seed=0, notices=False, in_memory=True).recording)
    worker = FigureWorker()
    worker.close()
    assert worker.plot(analysis, tmp_path / "f.png").read_bytes().startswith(b"\x89PNG")
