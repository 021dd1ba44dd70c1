import io
import sys

from nerfpose import progress


def test_log_mode_redraws_rarely(monkeypatch):
    monkeypatch.delenv("NERFPOSE_PROGRESS", raising=False)
    buf = io.StringIO()  # not a terminal
    monkeypatch.setattr(sys, "stderr", buf)
    assert progress.progress_kwargs()["mininterval"] == progress.LOG_INTERVAL_S
    clock = iter(range(0, 10**6, 1))  # every clock reading is 1 s later: a slow loop

    monkeypatch.setattr("tqdm.std.time", lambda: float(next(clock)))
    bar = progress.progress_bar(total=200, file=buf, desc="x")
    for _ in range(200):
        bar.update(1)
    bar.close()
    # about 200 s of work at one redraw per 30 s, not one line per update
    assert buf.getvalue().count("\r") <= 12


def test_env_switches(monkeypatch):
    monkeypatch.setenv("NERFPOSE_PROGRESS", "0")
    assert progress.progress_kwargs() == {"disable": True}
    monkeypatch.setenv("NERFPOSE_PROGRESS", "1")
    assert progress.progress_kwargs() == {}
