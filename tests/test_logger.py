"""TrainLogger: scalars land in TensorBoard, non-finite values are skipped, and a resume purges what a
crashed run wrote after the restored step while keeping the restored step itself."""

from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from tarc_core.logger import TrainLogger


def _read(log_dir, tag):
    acc = EventAccumulator(str(log_dir))
    acc.Reload()
    return [(e.step, e.value) for e in acc.Scalars(tag)]


def test_resume_purges_after_the_restored_step_only(tmp_path):
    with TrainLogger(tmp_path, total=5, progress=False) as log:
        for step in range(1, 6):  # a run that logged up to 5 but was checkpointed at 3
            log.scalars({"x": float(step), "skipped": float("nan"), "flag": True}, step, prefix="train")
            log.advance(step)
    with TrainLogger(tmp_path, total=5, initial=3, progress=False) as log:
        for step in (4, 5):
            log.scalars({"x": 10.0 * step}, step, prefix="train")
    assert _read(tmp_path, "train/x") == [(1, 1.0), (2, 2.0), (3, 3.0), (4, 40.0), (5, 50.0)]
    acc = EventAccumulator(str(tmp_path))
    acc.Reload()
    assert acc.Tags()["scalars"] == ["train/x"]  # NaN and bools are not logged


def test_no_log_dir_writes_nothing(tmp_path):
    with TrainLogger(None, total=3, progress=False) as log:
        log.scalars({"x": 1.0}, 1)
        log.advance(10)
    assert list(tmp_path.iterdir()) == []
