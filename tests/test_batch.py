"""``handtrack batch`` end to end (issue 17): real sessions, real Dask schedulers and workers on 127.0.0.1.

Sessions are made by the real ``handtrack synth`` (160x120, a few frames) and
tracked with a small budget; every result is compared row for row with
``track --workers 1`` run on the session alone. Dask processes are started by
the tests (``dask scheduler``, ``dask worker --no-nanny``), listen on
127.0.0.1 only, and are killed at the end.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import CHECK_FORMATS, REPO, check_format

from handtrack_cli.batch import DaskProcesses, TlsFiles, assign_names, expand_sources, load_manifest, plan_chunks
from handtrack_cli.cli import main
from handtrack_cli.io import read_poses

pytestmark = pytest.mark.xdist_group("batch")

FRAMES = 8
ROWS = ("frame_index", "poses", "keypoints", "score", "energy", "status", "landmarks_uv", "landmarks_presence",
        "skin_updates", "skin_uv_mean", "skin_uv_second_moment")
SMALL = """[pso]\nparticles = 8\ngenerations = 4\n[init]\nparticles = 16\ngenerations = 6\n"""
BOUND_S = 120  # a bound on every wait for a process, never a speed assert


def same_rows(a, b, rows_a=slice(None), rows_b=slice(None)) -> bool:
    return all(np.array_equal(getattr(a, k)[rows_a], getattr(b, k)[rows_b], equal_nan=True) for k in ROWS)


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("batch")
    (root / "small.toml").write_text(SMALL)
    for name, motion, seed, frames in (("wave", "wave", 1, FRAMES), ("fist", "fist", 2, FRAMES),
                                       ("other/wave", "rotate", 3, FRAMES), ("long", "wave", 4, 12)):
        assert main(["-q", "synth", str(root / name), "--motion", motion, "--frames", str(frames), "--seed",
                     str(seed), "--size", "160x120"]) == 0
    return root


@pytest.fixture(scope="module")
def reference(work) -> dict[str, object]:
    """Serial ``track --workers 1`` of each session alone, read back."""
    out = {}
    for name in ("wave", "fist", "other/wave", "long"):
        path = work / f"ref_{name.replace('/', '_')}.h5"
        assert main(["-q", "track", str(work / name), "-o", str(path), "--config", str(work / "small.toml"),
                     "--workers", "1"]) == 0
        out[name] = read_poses(path)
    return out


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def cluster(work):
    d = DaskProcesses(work / "cluster", workers=2)
    yield d
    d.close()


def batch(*args) -> int:
    return main(["-q", "batch", *map(str, args)])


# --- planning -----------------------------------------------------------------------------------------

def test_names_are_folder_names_made_unique_by_their_parents(tmp_path):
    """Sessions sharing a folder name get their parents' names; names given before are kept."""
    paths = [Path("/d/a/wave"), Path("/d/b/wave"), Path("/d/fist")]
    assert assign_names(paths) == {"/d/a/wave": "a_wave", "/d/b/wave": "b_wave", "/d/fist": "fist"}
    again = assign_names(paths + [Path("/e/a/wave")], known={"/d/a/wave": "a_wave", "/d/b/wave": "b_wave"})
    assert again["/d/a/wave"] == "a_wave" and again["/e/a/wave"] == "e_a_wave" and again["/d/fist"] == "fist"


def test_chunks_cover_every_frame_once_with_warm_up_before_all_but_the_first():
    """Chunks of C frames tile the session; each after the first starts OVERLAP frames earlier."""
    chunks = plan_chunks(12, 5, 2)
    assert [(c.first, c.end, c.tracked_from) for c in chunks] == [(0, 5, 0), (5, 10, 3), (10, 12, 8)]
    assert [(c.first, c.end) for c in plan_chunks(4, 5, 2)] == [(0, 4)]


def test_sources_from_globs_and_a_list_file(tmp_path):
    """Globs expand to directories and ``@list.txt`` lines are relative to the list; duplicates go."""
    for n in ("s1", "s2", "t1"):
        (tmp_path / n).mkdir()
    (tmp_path / "list.txt").write_text("# sessions\ns2\nt*\n\n")
    got = expand_sources([str(tmp_path / "s*"), "@" + str(tmp_path / "list.txt")])
    assert [p.name for p in got] == ["s1", "s2", "t1"]
    with pytest.raises(Exception, match="matches no directory"):
        expand_sources([str(tmp_path / "none*")])


def test_a_gpu_worker_takes_its_egl_device_from_its_environment():
    """EGL_DEVICE_ID in a worker's environment sets render.egl_device for EGL only; a bad value is an error."""
    from handtrack_cli.batch.execution import worker_config
    from handtrack_cli.config import Config
    from handtrack_cli.errors import HandtrackError

    egl = Config().override({"render.backend": "egl"})
    assert worker_config(egl, {"EGL_DEVICE_ID": "2"}).render.egl_device == 2
    assert worker_config(egl, {}).render.egl_device == 0
    assert worker_config(Config(), {"EGL_DEVICE_ID": "2"}).render.egl_device == 0
    with pytest.raises(HandtrackError, match="EGL_DEVICE_ID"):
        worker_config(egl, {"EGL_DEVICE_ID": "gpu0"})


def test_the_manifest_is_written_whole_and_read_back(tmp_path):
    """batch.json round-trips through save and load; a corrupt one is a one-line FormatError naming it."""
    from handtrack_cli.batch import ChunkEntry, Manifest, SessionEntry
    from handtrack_cli.config import Config
    from handtrack_cli.errors import FormatError

    m = Manifest(config=Config().to_dict(), chunk_frames=5, overlap=2,
                 sessions=[SessionEntry("a", "/x/a", 12, "failed", "bad", chunks=[ChunkEntry(0, 0, 5, 0)])])
    m.save(tmp_path)
    assert not list(tmp_path.glob(".*tmp"))
    back = load_manifest(tmp_path)
    assert back.sessions == m.sessions and back.config == m.config and back.chunk_frames == 5
    (tmp_path / "batch.json").write_text('{"format": "handtrack-batch", "version": 1}')
    with pytest.raises(FormatError, match="batch.json"):
        load_manifest(tmp_path)


# --- against a Dask scheduler and workers ------------------------------------------------------------

def test_three_sessions_on_a_dask_cluster_give_the_rows_of_serial_track(work, reference, cluster, capsys):
    """Three sessions (two sharing a name) on a scheduler with two workers: rows equal to ``track``'s."""
    out = work / "out_cluster"
    assert batch(work / "wave", work / "fist", work / "other" / "wave", "-o", out, "--config",
                 work / "small.toml", "--scheduler", cluster.address) == 0
    m = load_manifest(out)
    names = {s.name: s for s in m.sessions}
    assert set(names) == {f"{work.name}_wave", "fist", "other_wave"}
    for s in m.sessions:
        assert s.state == "done" and s.rows == FRAMES and not s.error
        key = {"fist": "fist", "other_wave": "other/wave"}.get(s.name, "wave")
        got = read_poses(out / f"{s.name}.h5")
        assert same_rows(got, reference[key]), s.name
        assert json.loads(got.attrs["config"]) == m.config
    if CHECK_FORMATS.exists():
        check_format("poses", out / "fist.h5")
    assert not list(out.glob("*.part"))


def test_a_rerun_does_no_work_and_exits_0(work, reference, cluster, capsys):
    """Re-running a finished batch tracks nothing, rewrites no result and exits 0."""
    out = work / "out_rerun"
    args = [work / "wave", work / "fist", "-o", out, "--config", work / "small.toml", "--jobs", "1"]
    assert batch(*args) == 0
    mtimes = {p.name: p.stat().st_mtime_ns for p in out.glob("*.h5")}
    capsys.readouterr()
    assert main(["batch", *map(str, args)]) == 0
    assert "0 tasks run, 0 frames tracked" in capsys.readouterr().out
    assert {p.name: p.stat().st_mtime_ns for p in out.glob("*.h5")} == mtimes
    m = load_manifest(out)
    assert m.runs[-1]["frames"] == 0 and all(s.state == "done" for s in m.sessions)


def test_a_result_damaged_after_the_batch_is_not_taken_for_done(work, reference, capsys):
    """A finished session's result cut short afterwards fails the re-run with its one-line error (it is not
    overwritten); the other session stays done."""
    out = work / "out_damaged"
    args = [work / "wave", work / "fist", "-o", out, "--config", work / "small.toml", "--jobs", "1"]
    assert batch(*args) == 0
    damaged = out / "fist.h5"
    damaged.write_bytes(damaged.read_bytes()[:5000])
    capsys.readouterr()
    assert main(["batch", *map(str, args)]) != 0
    states = {s.name: (s.state, s.error) for s in load_manifest(out).sessions}
    assert states["fist"][0] == "failed" and "fist.h5" in states["fist"][1] and "remove it" in states["fist"][1]
    assert states["wave"][0] == "done" and len(damaged.read_bytes()) == 5000
    assert main(["batch", *map(str, args)]) != 0  # and again: still failed, still saying how to mend it
    assert "remove it" in {s.name: s.error for s in load_manifest(out).sessions}["fist"]


def test_a_corrupt_session_is_reported_and_the_others_finish(work, reference, cluster, capsys):
    """A session whose session.json is garbage fails with its one-line error in batch.json; the rest finish."""
    bad = work / "corrupt"
    bad.mkdir(exist_ok=True)
    (bad / "rgb").mkdir(exist_ok=True)
    (bad / "depth").mkdir(exist_ok=True)
    (bad / "session.json").write_text("{not json")
    out = work / "out_corrupt"
    capsys.readouterr()
    code = batch(work / "fist", bad, "-o", out, "--config", work / "small.toml", "--scheduler", cluster.address)
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.startswith("handtrack: error: ") and "\n" not in err, err
    assert "1 of 2 sessions failed" in err and "corrupt" in err
    m = load_manifest(out)
    states = {s.name: (s.state, s.error) for s in m.sessions}
    assert states["fist"] == ("done", "")
    assert states["corrupt"][0] == "failed" and "session.json" in states["corrupt"][1]
    assert same_rows(read_poses(out / "fist.h5"), reference["fist"])


def test_killing_a_worker_mid_task_still_gives_complete_identical_results(work, reference, tmp_path):
    """SIGKILL of the worker writing a result: its task is rerun elsewhere and every row is as ``track``'s."""
    d = DaskProcesses(tmp_path / "cluster", workers=2)
    try:
        out = tmp_path / "out"
        cmd = [sys.executable, "-m", "handtrack_cli.cli", "-q", "batch", str(work / "wave"), str(work / "fist"),
               str(work / "long"), "-o", str(out), "--config", str(work / "small.toml"), "--scheduler", d.address]
        proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        victim = None
        deadline = time.monotonic() + BOUND_S
        while victim is None and time.monotonic() < deadline and proc.poll() is None:
            for w in d.workers:
                open_parts = [os.readlink(f) for f in Path(f"/proc/{w.pid}/fd").glob("*")
                              if _link(f).endswith(".h5.part")] if w.poll() is None else []
                if open_parts and _rows(open_parts[0]) >= 2:
                    victim = w
                    w.kill()
                    break
            time.sleep(0.05)
        stdout, stderr = proc.communicate(timeout=BOUND_S)
        assert victim is not None, "no worker was caught writing a result"
        assert proc.returncode == 0, stderr
        m = load_manifest(out)
        for s in m.sessions:
            assert s.state == "done", (s.name, s.error)
            assert same_rows(read_poses(out / f"{s.name}.h5"), reference[s.name]), s.name
    finally:
        d.close()


def _link(f: Path) -> str:
    try:
        return os.readlink(f)
    except OSError:
        return ""


def _rows(path: str) -> int:
    from handtrack_cli.io import count_rows

    return count_rows(path) or 0


def test_a_bad_scheduler_address_is_a_one_line_error_within_seconds(work, tmp_path):
    """Nothing listens at the address: one line naming it, exit 2, well before a minute."""
    address = f"tcp://127.0.0.1:{free_port()}"
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "handtrack_cli.cli", "batch", str(work / "fist"), "-o",
                        str(tmp_path / "out"), "--scheduler", address], cwd=REPO, capture_output=True, text=True,
                       timeout=BOUND_S)
    elapsed = time.monotonic() - t0
    err = r.stderr.strip()
    assert r.returncode == 2 and err.startswith("handtrack: error: ") and "\n" not in err, err
    assert address in err and "Traceback" not in err
    assert elapsed < 60, elapsed  # the connection timeout is 5 s; a bound, not a speed assert


def test_an_address_that_answers_but_is_no_dask_scheduler_is_a_one_line_error_within_seconds(work, tmp_path):
    """A server that accepts the connection and never speaks (a dashboard port, another service): one line, exit 2."""
    import threading

    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen()
    held = []
    threading.Thread(target=lambda: held.append(server.accept()), daemon=True).start()
    address = f"tcp://127.0.0.1:{server.getsockname()[1]}"
    try:
        t0 = time.monotonic()
        r = subprocess.run([sys.executable, "-m", "handtrack_cli.cli", "batch", str(work / "fist"), "-o",
                            str(tmp_path / "out"), "--scheduler", address], cwd=REPO, capture_output=True, text=True,
                           timeout=BOUND_S)
        elapsed = time.monotonic() - t0
    finally:
        server.close()
    err = r.stderr.strip()
    assert r.returncode == 2 and err.startswith("handtrack: error: ") and "\n" not in err, err
    assert address in err and "handshake" in err
    assert elapsed < 60, elapsed  # a bound, not a speed assert


def test_rows_another_configuration_wrote_are_refused_not_deleted(work, tmp_path, capsys):
    """A session's partial file from another configuration (its batch.json gone) fails with one line and stays."""
    out = tmp_path / "out"
    out.mkdir()
    part = out / "fist.h5.part"
    assert main(["-q", "track", str(work / "fist"), "-o", str(part), "--config", str(work / "small.toml"),
                 "--workers", "1", "--end", "3", "--seed", "5"]) == 0
    before = part.read_bytes()
    capsys.readouterr()
    assert batch(work / "fist", "-o", out, "--config", work / "small.toml", "-j", "1") == 2
    err = capsys.readouterr().err
    assert "1 of 1 sessions failed" in err, err
    entry = load_manifest(out).sessions[0]
    assert entry.state == "failed" and "another configuration" in entry.error and "pso.seed" in entry.error
    assert part.read_bytes() == before


def test_an_output_of_another_session_is_not_taken_as_finished(work, reference, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    done = tmp_path / "wave.h5"
    assert main(["-q", "track", str(work / "wave"), "-o", str(done), "--config", str(work / "small.toml"),
                 "--workers", "1"]) == 0
    shutil.copy(done, out / "fist.h5")  # wave's rows where fist's result goes
    capsys.readouterr()
    assert batch(work / "fist", work / "wave", "-o", out, "--config", work / "small.toml", "-j", "1") == 2
    err = capsys.readouterr().err.strip()
    assert "1 of 2 sessions failed" in err and "fist.h5: already exists, written for session" in err, err
    states = {s.name: (s.state, s.error) for s in load_manifest(out).sessions}
    assert states["wave"] == ("done", "") and states["fist"][0] == "failed"  # the others go on


def test_a_tls_scheduler_is_used_with_the_certificates_given(work, reference, tmp_path, capsys):
    """A scheduler and worker speaking only TLS: the batch runs with --tls-* flags, and without them is a
    one-line error."""
    if shutil.which("openssl") is None:
        pytest.skip("openssl is needed to make a test certificate")
    cert, key = tmp_path / "cert.pem", tmp_path / "key.pem"
    subprocess.run(["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", str(key), "-out",
                    str(cert), "-days", "2", "-subj", "/CN=localhost", "-addext",
                    "subjectAltName=IP:127.0.0.1,DNS:localhost"], check=True, capture_output=True, timeout=60)
    tls = TlsFiles(str(cert), str(cert), str(key))
    with DaskProcesses(tmp_path / "cluster", workers=1, tls=tls) as d:
        assert d.address.startswith("tls://127.0.0.1:")
        out = tmp_path / "out"
        assert batch(work / "fist", "-o", out, "--config", work / "small.toml", "--scheduler", d.address,
                     "--tls-ca-file", cert, "--tls-cert", cert, "--tls-key", key) == 0
        assert same_rows(read_poses(out / "fist.h5"), reference["fist"])
        capsys.readouterr()
        assert batch(work / "fist", "-o", tmp_path / "out2", "--scheduler", d.address) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("handtrack: error: ") and "\n" not in err and "certificates" in err, err


# --- local processes ---------------------------------------------------------------------------------

def test_the_local_cluster_listens_on_127_0_0_1_only():
    """Every socket the --jobs cluster listens on (scheduler, its HTTP server, workers) is on 127.0.0.1."""
    import psutil

    from handtrack_cli.batch import dask_client

    me = psutil.Process()
    before = {p.pid for p in me.children(recursive=True)}
    with dask_client(2) as (client, description):
        assert "127.0.0.1" in description
        started = [p for p in me.children(recursive=True) if p.pid not in before]
        listening = [c.laddr.ip for p in [me, *started]
                     for c in p.net_connections(kind="inet") if c.status == psutil.CONN_LISTEN]
        assert len(listening) >= 3 and set(listening) == {"127.0.0.1"}, listening


def test_jobs_start_a_local_cluster_and_a_chunked_run_joins_correctly(work, reference, tmp_path):
    """--jobs 2 --chunk 5 --overlap 2 on a 12-frame session: rows are those of ``track`` over each
    chunk's frames with its warm-up rows dropped (the first chunk's: ``track --end 5``, whose backward pass
    over the start ends where the chunk ends)."""
    out = tmp_path / "out"
    assert batch(work / "long", "-o", out, "--config", work / "small.toml", "--jobs", "2", "--chunk", "5",
                 "--overlap", "2") == 0
    joined = read_poses(out / "long.h5")
    assert joined.frame_index.tolist() == list(range(12))
    chunks = json.loads(joined.attrs["batch_chunks"])
    assert {k: chunks[1][k] for k in ("first", "end", "tracked_from")} == {"first": 5, "end": 10, "tracked_from": 3}
    for k, (start, first, end) in enumerate(((0, 0, 5), (3, 5, 10), (8, 10, 12))):
        ref = tmp_path / f"ref_{start}.h5"
        assert main(["-q", "track", str(work / "long"), "-o", str(ref), "--config", str(work / "small.toml"),
                     "--workers", "1", "--start", str(start), "--end", str(end)]) == 0
        alone = read_poses(ref)
        assert same_rows(joined, alone, slice(first, end), slice(first - start, None))
        # the hand each chunk learned from its own frames is kept beside its frames
        assert chunks[k]["hand_model"] == json.loads(alone.attrs["hand_model"])
        assert chunks[k]["hand_estimate"] == json.loads(alone.attrs["hand_estimate"])
    assert not (out / ".chunks").exists()
    m = load_manifest(out)
    assert "127.0.0.1" in m.executor and [c.state for c in m.sessions[0].chunks] == ["done"] * 3


@pytest.fixture(scope="module")
def longest(work) -> object:
    """A 48-frame session (so an interrupt after its third row lands well before the end, also on a busy
    machine) and its serial ``track --workers 1`` rows."""
    assert main(["-q", "synth", str(work / "longest"), "--motion", "wave", "--frames", "48", "--seed", "4",
                 "--size", "160x120"]) == 0
    path = work / "ref_longest.h5"
    assert main(["-q", "track", str(work / "longest"), "-o", str(path), "--config", str(work / "small.toml"),
                 "--workers", "1"]) == 0
    return read_poses(path)


@pytest.mark.parametrize("jobs", ["1", "2"])
def test_ctrl_c_keeps_the_manifest_current_and_a_rerun_finishes_identically(work, reference, longest, tmp_path, jobs):
    """SIGINT to the batch's process group mid-run (as a terminal's Ctrl-C): exit 130, batch.json says
    what is left, and the re-run resumes to ``track``'s rows."""
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "handtrack_cli.cli", "-q", "batch", str(work / "longest"), str(work / "fist"), "-o",
           str(out), "--config", str(work / "small.toml"), "--jobs", jobs]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    deadline = time.monotonic() + BOUND_S
    while time.monotonic() < deadline and proc.poll() is None and _rows(str(out / "longest.h5.part")) < 3:
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=BOUND_S)
    assert proc.returncode == 130 and "interrupted" in err and "Traceback" not in err, err
    m = load_manifest(out)
    states = {s.name: s.state for s in m.sessions}
    if jobs == "1":  # in this process the interruption is at once; Dask tasks stop within a few rows
        assert states["longest"] == "pending"
    for name in ("longest", "fist"):  # the manifest says what the files are
        assert states[name] in ("pending", "done")
        assert (out / f"{name}.h5").exists() == (states[name] == "done")
        assert not ((out / f"{name}.h5").exists() and (out / f"{name}.h5.part").exists())
    assert "pending" in states.values()
    assert subprocess.run(cmd, cwd=REPO, capture_output=True, timeout=BOUND_S).returncode == 0
    assert same_rows(read_poses(out / "longest.h5"), longest)
    assert same_rows(read_poses(out / "fist.h5"), reference["fist"])
    assert not list(out.glob("*.part")) and not list(out.glob("*.lock"))


def test_batch_has_tracks_hand_options_and_a_number_holds_the_scale_as_in_track(capsys):
    from handtrack_cli.commands._common import hand_overrides
    from handtrack_cli.config import ConfigError

    assert main(["batch", "--help"]) == 0
    text = capsys.readouterr().out
    assert all(option in text for option in ("--hand-scale", "--hand ", "--left", "--landmarks"))
    held = hand_overrides("0.9", None, None, "off")
    assert held["hand.hand_scale"] == 0.9 and held["hand.estimate_scale"] is False
    assert held["landmarks.enabled"] is False
    assert hand_overrides("auto", None, True, None)["hand.estimate_scale"] is True
    with pytest.raises(ConfigError, match="contradicts"):
        hand_overrides(None, "right", True, None)


def test_a_bad_skin_model_is_one_line_before_any_task(work, tmp_path, capsys):
    bad = tmp_path / "skin.json"
    bad.write_text("{bad")
    capsys.readouterr()
    assert batch(work / "fist", work / "wave", "-o", tmp_path / "out", "--skin", bad, "-j", "1") == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"handtrack: error: {bad}: not valid JSON") and "\n" not in err, err
    assert not (tmp_path / "out").exists()  # no task ran, no manifest of failed sessions
