"""Real signals to real ``quadrig`` subprocesses: nothing is left running, nothing partial.

* SIGTERM of ``quadrig sweep ... | cat`` stops the worker pool like Ctrl-C (one line
  ``quadrig: terminated``, exit 143) and ``cat`` sees end of file at once;
* SIGKILL of the sweep leaves no worker, forkserver or resource tracker behind (the
  workers notice their dead parent within a few seconds);
* SIGTERM during ``quadrig run`` finalizes the recording (``quadrig info`` reads it,
  status interrupted (SIGTERM));
* SIGTERM during ``quadrig render`` leaves neither the video nor its temporary file.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"),
                                reason="signals and /proc: Linux")

QUADRIG = str(Path(sys.executable).with_name("quadrig"))
ENV = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
#: A sweep far longer than any test waits (800 runs of 10 s on 2 workers).
LONG_SWEEP = ["sweep", "--controllers", "lqr", "--n", "400", "--duration", "10",
              "--workers", "2", "--no-progress"]


# ------------------------------------------------------------------ process helpers
def _stat(pid: int) -> tuple[int, str, int] | None:
    """(parent pid, state, start time) of ``pid`` from /proc; None if gone."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            fields = f.read().rsplit(b")", 1)[1].split()
        return int(fields[1]), fields[0].decode(), int(fields[19])
    except (OSError, ValueError, IndexError):
        return None


def descendants(pid: int) -> dict[int, int]:
    """Every process below ``pid`` (children, grandchildren ...): pid -> start time."""
    table = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            st = _stat(int(d))
            if st is not None:
                table[int(d)] = st
    out: dict[int, int] = {}
    todo = [pid]
    while todo:
        parent = todo.pop()
        for p, (ppid, _, start) in table.items():
            if ppid == parent and p not in out:
                out[p] = start
                todo.append(p)
    return out


def running(procs: dict[int, int]) -> list[int]:
    """The processes of ``procs`` still running (same pid and start time, no zombie)."""
    left = []
    for pid, start in procs.items():
        st = _stat(pid)
        if st is not None and st[2] == start and st[1] not in ("Z", "X"):
            left.append(pid)
    return left


def wait_for(cond, timeout: float, what: str, step: float = 0.05):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        v = cond()
        if v:
            return v
        time.sleep(step)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def read_to_eof(stream, timeout: float) -> bytes:
    """All of ``stream`` until end of file; fails if the writers keep it open."""
    box: list[bytes] = []
    t = threading.Thread(target=lambda: box.append(stream.read()), daemon=True)
    t.start()
    t.join(timeout)
    assert box, f"the pipe stayed open {timeout} s (a process still holds it)"
    return box[0]


def _kill_all(procs) -> None:
    for pid in procs:
        try:
            os.kill(pid, signal.SIGKILL)
        except OSError:
            pass


def sweep_piped_to_cat(tmp_path: Path):
    """``quadrig sweep ... | cat`` with its workers started: (sweep, cat, descendants)."""
    sweep = subprocess.Popen([QUADRIG, *LONG_SWEEP, "--out-dir", str(tmp_path / "out")],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=ENV,
                             cwd=tmp_path)
    cat = subprocess.Popen(["cat"], stdin=sweep.stdout, stdout=subprocess.PIPE)
    sweep.stdout.close()  # only cat and the sweep's processes hold the pipe now
    # resource tracker + forkserver + 2 workers
    kids = wait_for(lambda: (d := descendants(sweep.pid)) and len(d) >= 4 and d, 60,
                    "the sweep's worker processes")
    time.sleep(0.5)  # the workers are running tasks
    return sweep, cat, descendants(sweep.pid) or kids


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL], ids=["SIGTERM", "SIGKILL"])
@pytest.mark.slow
def test_signalled_sweep_leaves_no_process_and_closes_its_pipe(tmp_path, sig):
    sweep, cat, kids = sweep_piped_to_cat(tmp_path)
    try:
        sweep.send_signal(sig)
        read_to_eof(cat.stdout, 10)  # `quadrig sweep ... | cat` ends
        rc = sweep.wait(10)
        err = sweep.stderr.read().decode()
        wait_for(lambda: not running(kids), 5, f"processes {running(kids)} to end", 0.1)
        assert cat.wait(5) == 0
    finally:
        _kill_all(running(kids))
        for p in (sweep, cat):
            if p.poll() is None:
                p.kill()
                p.wait()
        for f in (sweep.stderr, cat.stdout):
            f.close()
    if sig == signal.SIGTERM:
        assert rc == 128 + signal.SIGTERM
        assert err.splitlines()[-1] == "quadrig: terminated", err
        assert "Traceback" not in err, err
    else:
        assert rc == -signal.SIGKILL
    out = tmp_path / "out"
    assert not out.exists() or not list(out.iterdir())  # nothing written, nothing partial


def writes_into(d: Path) -> bool:
    """A process has a file of directory ``d`` open (its temporary output: unnamed, or
    named ``.NAME.<random>.partial``)."""
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            fds = os.listdir(f"/proc/{pid}/fd")
        except OSError:
            continue
        for fd in fds:
            try:
                if os.readlink(f"/proc/{pid}/fd/{fd}").startswith(f"{d}/"):
                    return True
            except OSError:
                continue
    return False


def terminate_when(cmd: list[str], cwd: Path, ready, what: str,
                   settle_s: float) -> tuple[int, str]:
    """Start ``cmd``, wait until ``ready()``, then ``settle_s``, send SIGTERM; returns the
    exit status and stderr (the process is killed if it outlives the test)."""
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=ENV, cwd=cwd)
    try:
        wait_for(ready, 60, what)
        time.sleep(settle_s)
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=20)
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()
    return p.returncode, err.decode()


@pytest.fixture(scope="module")
def interrupted_run(tmp_path_factory):
    """A ``quadrig run`` of 600 s terminated (SIGTERM) a moment after it started."""
    d = tmp_path_factory.mktemp("run")
    rec = d / "run.mcap"
    # the header is written when the loop starts; let a few chunks be flushed
    rc, err = terminate_when([QUADRIG, "run", "--controller", "lqr", "--duration", "600",
                              "--out", str(rec)], d,
                             lambda: rec.exists() and rec.stat().st_size > 0,
                             "the recording", settle_s=1.0)
    return d, rec, rc, err


@pytest.mark.slow
def test_sigterm_during_run_finalizes_the_recording(interrupted_run):
    d, rec, rc, err = interrupted_run
    assert rc == 128 + signal.SIGTERM
    assert err.splitlines() == ["quadrig: terminated"], err
    info = subprocess.run([QUADRIG, "info", str(rec)], capture_output=True, text=True,
                          env=ENV, timeout=60)
    assert info.returncode == 0, info.stderr
    assert "interrupted (SIGTERM)" in info.stdout, info.stdout
    assert sorted(p.name for p in d.iterdir()) == ["run.mcap"]  # no temporary file


@pytest.mark.slow
def test_sigterm_during_render_leaves_no_partial_file(interrupted_run, tmp_path):
    _, rec, _, _ = interrupted_run
    video = tmp_path / "video.mp4"
    rc, err = terminate_when([QUADRIG, "render", str(rec), "-o", str(video), "--size",
                              "320x180"], tmp_path, lambda: writes_into(tmp_path),
                             "the video's temporary file", settle_s=0.5)
    assert rc == 128 + signal.SIGTERM, err
    assert err.splitlines() == ["quadrig: terminated"], err
    assert list(tmp_path.iterdir()) == []  # neither the video nor its temporary file


def test_the_cli_restores_the_signal_handlers():
    from quadrig_mj.cli.main import main

    before = signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGHUP)
    assert main(["info", "/nonexistent/x.mcap"]) == 2
    assert (signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGHUP)) == before


def test_an_ignored_sigterm_stays_ignored():
    """``nohup``-style: a signal the caller ignores is not turned into an exception."""
    from quadrig_mj.cli.main import terminate_as_interrupt

    old = signal.signal(signal.SIGHUP, signal.SIG_IGN)
    try:
        with terminate_as_interrupt():
            assert signal.getsignal(signal.SIGHUP) is signal.SIG_IGN
            assert signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL
    finally:
        signal.signal(signal.SIGHUP, old)


def test_sweep_tables_and_plots_are_written_aside_and_never_through_a_symlink(tmp_path):
    from quadrig_mj.studies.tables import SweepTable, plot_summary

    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    out = tmp_path / "out"
    out.mkdir()
    (out / "runs.csv").symlink_to(victim)
    (out / "itse.png").symlink_to(victim)
    table = SweepTable([{"job_id": 0, "controller": "lqr", "status": "ok", "itse": 0.5,
                         "max_final_error_rad": 0.0}])
    table.write_csv(out / "runs.csv")
    plot_summary(table, out / "itse.png")
    assert victim.read_text() == "precious"
    assert not (out / "runs.csv").is_symlink() and not (out / "itse.png").is_symlink()
    assert (out / "runs.csv").read_text().startswith("job_id,controller")
    assert (out / "itse.png").read_bytes()[:4] == b"\x89PNG"
    assert sorted(p.name for p in out.iterdir()) == ["itse.png", "runs.csv"]  # no temporary


def test_a_failed_table_write_leaves_the_old_file_and_no_temporary(tmp_path, monkeypatch):
    from quadrig_mj import outputs
    from quadrig_mj.errors import QuadrigError
    from quadrig_mj.studies.tables import SweepTable

    old = tmp_path / "runs.csv"
    old.write_text("old\n")

    def full(self, data):
        raise OSError(28, "No space left on device", self.name)

    monkeypatch.setattr(outputs.NamedFile, "write", full)
    with pytest.raises(QuadrigError, match="No space left"):
        SweepTable([{"job_id": 0}]).write_csv(old)
    assert old.read_text() == "old\n" and [p.name for p in tmp_path.iterdir()] == ["runs.csv"]


@pytest.mark.slow
def test_sigterm_of_tune_stops_its_workers(tmp_path):
    p = subprocess.Popen([QUADRIG, "tune", "lqr", "--out", str(tmp_path / "t.toml")],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=ENV,
                         cwd=tmp_path)
    kids: dict[int, int] = {}
    try:
        wait_for(lambda: len(descendants(p.pid)) >= 3, 60, "tune's worker processes")
        time.sleep(0.5)
        kids = descendants(p.pid)
        p.send_signal(signal.SIGTERM)
        read_to_eof(p.stdout, 10)
        rc = p.wait(10)
        err = p.stderr.read().decode()
        wait_for(lambda: not running(kids), 5, f"processes {running(kids)} to end", 0.1)
    finally:
        _kill_all(running(kids))
        if p.poll() is None:
            p.kill()
            p.wait()
        p.stdout.close()
        p.stderr.close()
    assert rc == 128 + signal.SIGTERM and err.splitlines() == ["quadrig: terminated"], err
    assert list(tmp_path.iterdir()) == []


def test_the_ending_line_is_claimed_once(monkeypatch, capsys):
    """The main thread and the exit guard race to print the line about the ending signal;
    whoever claims it first prints it, the other stays quiet (also across threads)."""
    import threading

    from quadrig_mj.cli import main as cli_main

    monkeypatch.setattr(cli_main, "_reported", False)
    assert cli_main._signalled(15) == 143
    assert cli_main._signalled(15) == 143  # a second report prints nothing
    assert capsys.readouterr().err.count("quadrig: terminated") == 1
    assert not cli_main._claim_report()  # the guard's turn: already said
    monkeypatch.setattr(cli_main, "_reported", False)
    wins: list[bool] = []
    start = threading.Barrier(8)

    def claim() -> None:
        start.wait()
        wins.append(cli_main._claim_report())

    threads = [threading.Thread(target=claim) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(wins) == [False] * 7 + [True]
