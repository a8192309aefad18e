"""Hostile input on the side of the studies, the cache, the output folders and the command
line: links planted in an output folder, integers beyond the type that carries them, a full
disk, a study killed with kill -9, input nested or long enough to break a parser or a
message, corrupted cache entries, a parameter spelled twice.

The references are independent of the code under test: a listing of everything outside the
output folder (taken with ``os.lstat``, before and after), the ranges of the FMI and TOML
integer types (an FMI 2.0 Integer is 32-bit, a TOML integer 64-bit), the rows of the same
study run without a fault, the process table (``/proc``), and the start values computed
directly by :func:`tpsmc.cosim.closed_loop.closed_loop_start_values`.
"""

import errno
import json
import os
import re
import stat
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

import pytest

from study_process import fmu_study_file, kill_study_after_rows, read_jsonl
from waiting import wait_for
from tpsmc import cache, output
from tpsmc.cache import CacheError
from tpsmc.cli import main
from tpsmc.output import OutputError, OutputFolder, write_file
from tpsmc.scenario import load_scenario
from tpsmc.sweep import Study, StudyError, run_study
from tpsmc.sweep.runners import clear_runner_cache

PY = sys.executable
INT32 = "must be an integer in the 32-bit range of an FMI Integer [-2147483648, 2147483647]"
LINK = "is a symbolic link: tpsmc does not follow links inside the output folder"
ENOSPC = os.strerror(errno.ENOSPC)
LINUX = sys.platform.startswith("linux") and Path("/proc/self/stat").exists()

LIB = """
[study]
name = "t"
engine = "library"
scenario = "fig56"
stop_time = 0.02
step = 1e-3
"""
KBAR = """
[sampling]
method = "list"
[parameters]
controller.kbar = [0.05, 0.1, 0.2, 0.5, 1.0, 2.0]
"""


def _write(path: Path, text: str) -> Path:
    path.write_text(textwrap.dedent(text))
    return path


def _fmu_study(path: Path, fmus, body: str, *, stop_time: float = 0.1) -> Path:
    return fmu_study_file(path, fmus, body, stop_time=stop_time, name="f")


def listing(root: Path) -> dict:
    """``{path: (kind, size, mtime_ns, link target)}`` of everything under ``root``, links
    not followed."""
    out = {}
    for folder, dirs, files in os.walk(root):
        for name in dirs + files:
            p = Path(folder) / name
            st = p.lstat()
            out[str(p)] = (stat.S_IFMT(st.st_mode), st.st_size, st.st_mtime_ns,
                           os.readlink(p) if p.is_symlink() else None)
    return out


@pytest.fixture
def outside(tmp_path):
    """A folder outside every output folder, with a file and a folder a link can point to."""
    root = tmp_path / "outside"
    (root / "dir").mkdir(parents=True)
    (root / "victim.txt").write_text("not yours\n")
    (root / "dir" / "keep.txt").write_text("not yours either\n")
    return root


def _run(path, out, **kw):
    return run_study(path, out, workers=kw.pop("workers", 0), progress=False,
                     plots=kw.pop("plots", False), log=lambda m: None, **kw)


# ---------------------------------------------------------------------------
# 1. no link inside an output folder is followed for writing


STUDY_ENTRIES = [("summary.json", False), ("summary.txt", False), ("runs.jsonl", False),
                 ("results.csv", False), ("manifest.json", False), ("study.toml", False),
                 (".lock", False), ("plots", True), ("records", True), ("fmus", True)]


@pytest.mark.parametrize("name, is_dir", STUDY_ENTRIES)
@pytest.mark.parametrize("how", ["resume", "overwrite", "first run"])
def test_a_link_in_a_study_folder_is_refused_by_name(tmp_path, outside, name, is_dir, how):
    """Resume once appended to a planted runs.jsonl link and wrote summary.json, plots/
    through links outside the folder."""
    path = _write(tmp_path / "s.toml", LIB + KBAR)
    out = tmp_path / "out"
    if how == "first run":
        out.mkdir()
    else:
        _run(path, out, plots=True)
    entry = out / name
    if entry.is_dir() and not entry.is_symlink():
        for p in entry.iterdir():
            p.unlink()
        entry.rmdir()
    elif entry.exists():
        entry.unlink()
    entry.symlink_to(outside / ("dir" if is_dir else "victim.txt"))
    before = listing(outside)
    with pytest.raises(OutputError) as err:
        _run(path, out, plots=True, resume=how == "resume", overwrite=how == "overwrite")
    assert str(err.value).startswith(f"{str(entry)!r} {LINK}")
    assert listing(outside) == before
    assert entry.is_symlink()  # the user's link is left as it was


@pytest.mark.parametrize("name, is_dir", [("runs.jsonl", False), (".lock", False),
                                          ("summary.json", False), ("plots", True)])
def test_without_dir_fd_a_link_is_refused_too(tmp_path, outside, monkeypatch, name, is_dir):
    """The path-based fallback of platforms without dir_fd and O_NOFOLLOW (Windows)."""
    monkeypatch.setattr(output, "_DIR_FD", False)
    monkeypatch.setattr(output, "_NOFOLLOW", 0)
    path = _write(tmp_path / "s.toml", LIB + KBAR)
    out = tmp_path / "out"
    _run(path, out, plots=True)
    entry = out / name
    if is_dir:
        for p in entry.iterdir():
            p.unlink()
        entry.rmdir()
    else:
        entry.unlink()
    entry.symlink_to(outside / ("dir" if is_dir else "victim.txt"))
    before = listing(outside)
    with pytest.raises(OutputError, match=re.escape(f"{str(entry)!r} {LINK}")):
        _run(path, out, plots=True, resume=True)
    assert listing(outside) == before


def test_the_command_line_refuses_a_link_in_a_study_folder(tmp_path, outside, capsys):
    path = _write(tmp_path / "s.toml", LIB + KBAR)
    out = tmp_path / "out"
    out.mkdir()
    (out / "runs.jsonl").symlink_to(outside / "victim.txt")
    before = listing(outside)
    code = main(["sweep", str(path), "--out", str(out), "--workers", "0", "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2 and err.strip().splitlines() == [
        f"tpsmc sweep: error: {str(out / 'runs.jsonl')!r} {LINK}; remove the link or choose "
        f"another output folder"]
    assert listing(outside) == before


@pytest.mark.skipif(not output._DIR_FD, reason="no dir_fd on this platform")
def test_a_folder_swapped_for_a_link_while_it_is_written_is_not_followed(tmp_path, outside):
    """An OutputFolder holds its folder open: names resolve in the folder it opened."""
    out = tmp_path / "out"
    with OutputFolder(out) as folder, folder.folder("plots") as plots:
        moved = tmp_path / "moved"
        out.rename(moved)
        out.symlink_to(outside / "dir")
        (moved / "plots").rename(moved / "plots.moved")
        (moved / "plots").symlink_to(outside / "dir")
        before = listing(outside)
        folder.write_bytes("summary.txt", b"s\n")
        plots.write_bytes("a.png", b"p")
    assert listing(outside) == before
    assert (moved / "summary.txt").read_bytes() == b"s\n"
    assert (moved / "plots.moved" / "a.png").read_bytes() == b"p"


def test_write_file_refuses_a_link_and_leaves_no_temporary_file(tmp_path, outside):
    folder = tmp_path / "out"
    folder.mkdir()
    (folder / "x.fmu").symlink_to(outside / "victim.txt")
    before = listing(outside)
    with pytest.raises(OutputError, match=re.escape(f"{str(folder / 'x.fmu')!r} {LINK}")):
        write_file(folder / "x.fmu", b"zip")
    assert listing(outside) == before
    assert sorted(p.name for p in folder.iterdir()) == ["x.fmu"]
    # a regular file is replaced as a whole; a failed write leaves the old one
    write_file(folder / "y.csv", b"old")
    with pytest.raises(ZeroDivisionError), output.atomic_file(folder / "y.csv") as f:
        f.write(b"half")
        1 / 0
    assert (folder / "y.csv").read_bytes() == b"old"
    assert sorted(p.name for p in folder.iterdir()) == ["x.fmu", "y.csv"]


@pytest.mark.parametrize("name, is_dir, extra", [
    ("fig56.csv", False, ["--no-plot"]),
    ("fig56.png", False, []),
    ("fig56.partial.csv", False, ["--no-plot"]),
    ("summary.csv", False, ["--no-plot"]),
    ("fmus", True, ["--no-plot", "--engine", "master"]),
])
def test_simulate_and_figures_refuse_a_link_in_their_output_folder(tmp_path, outside, capsys,
                                                                   name, is_dir, extra):
    out = tmp_path / "out"
    out.mkdir()
    (out / name).symlink_to(outside / ("dir" if is_dir else "victim.txt"))
    before = listing(outside)
    cmd = "figures" if name == "summary.csv" else "simulate"
    which = ["--scenarios", "fig56"] if cmd == "figures" else ["--scenario", "fig56"]
    argv = [cmd, *which, "--engine", "library", "--stop-time", "0.01", "--out", str(out),
            *extra]
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 2 and f"{str(out / name)!r} {LINK}" in err, err
    assert "Traceback" not in err and "internal error" not in err
    assert listing(outside) == before


def test_build_refuses_a_link_in_its_output_folder(tmp_path, outside, capsys):
    from tpsmc.export.native import native_available

    out = tmp_path / "out"
    out.mkdir()
    (out / "TPSMC_Plant.fmu").symlink_to(outside / "victim.txt")
    before = listing(outside)
    kind = "--native" if native_available() else "--pythonfmu"
    code = main(["build", "--scenario", "fig56", "--out", str(out), kind])
    err = capsys.readouterr().err
    assert code == 2 and f"{str(out / 'TPSMC_Plant.fmu')!r} {LINK}" in err, err
    assert listing(outside) == before


# ---------------------------------------------------------------------------
# 2. integers are checked against the type that carries them, in every engine


def test_the_library_refuses_the_seeds_the_plant_fmu_refuses():
    """2**62 and 2**64 + 2**62 once gave the same library run (the seed wrapped mod 2**64);
    the plant FMU's w_seed is an FMI Integer."""
    sc = load_scenario("fig56")
    for seed in (2**62, 2**64 + 2**62, 2**31, -2**31 - 1):
        with pytest.raises(ValueError, match=re.escape(f"w_seed = {seed} {INT32}")):
            sc.with_overrides({"plant.w_seed": seed})
    for seed in (2**31 - 1, -2**31):  # the ends of the type are values of it, unchanged
        p = sc.with_overrides({"plant.w_seed": seed}).plant_params
        assert p.w_seed == seed and p.disturbance().seed == seed % 2**64


def test_the_fmi_3_plant_carries_w_seed_in_32_bits_too(native3_fmus):
    """So one bound holds in every engine: FMI 2.0 Integer, FMI 3.0 Int32, the library."""
    from fmpy import read_model_description

    from tpsmc.export.native import native_available
    from tpsmc.runtime.variables import INTEGER_RANGES

    if not native_available():
        pytest.skip("no C compiler: no native FMI 3.0 plant")
    md = read_model_description(str(native3_fmus("fig56").plant_fmu))
    [seed] = [v for v in md.modelVariables if v.name == "w_seed"]
    assert seed.type == "Int32" and INTEGER_RANGES["Int32"] == INTEGER_RANGES["Integer"] == \
        (-2**31, 2**31 - 1)


def test_the_disturbance_takes_a_64_bit_seed_and_nothing_wider():
    from plant_models.disturbance import Disturbance

    t = [0.0105, 0.5, 3.25]
    # a negative seed is its two's complement, as C's conversion to uint64_t takes it
    assert [Disturbance(0, 1, 1e-3, -1)(x) for x in t] == \
           [Disturbance(0, 1, 1e-3, 2**64 - 1)(x) for x in t]
    for seed in (2**64, -2**63 - 1, 10**400):
        with pytest.raises(ValueError, match="must be a 64-bit integer"):
            Disturbance(0, 1, 1e-3, seed)


def test_both_engines_refuse_a_seed_outside_the_fmi_integer_with_one_message(tmp_path,
                                                                             built_fmus):
    fmus = built_fmus("fig56")
    body = "[fixed]\nplant.w_seed = 4611686018427387904\n" + KBAR
    messages = []
    for engine, path in (("fmu", _fmu_study(tmp_path / "f.toml", fmus, body)),
                         ("library", _write(tmp_path / "l.toml", LIB + body))):
        with pytest.raises(StudyError) as err:
            _run(path, tmp_path / f"out_{engine}")
        messages.append(str(err.value))
        assert not (tmp_path / f"out_{engine}").exists()  # refused before anything is written
    assert messages[0] == messages[1] == (
        f"[fixed] plant.w_seed = 4611686018427387904: plant.w_seed = 4611686018427387904 "
        f"{INT32}")
    # the ends of a range are checked the same way
    rng = "[sampling]\nmethod = \"random\"\nn = 3\nseed = 1\n[parameters]\n" \
          "plant.w_seed = { low = 0, high = 4294967295, integer = true }\n"
    with pytest.raises(StudyError, match=re.escape(f"[parameters] plant.w_seed = 4294967295: "
                                                   f"plant.w_seed = 4294967295 {INT32}")):
        _run(_write(tmp_path / "r.toml", LIB + rng), tmp_path / "out_r")


@pytest.mark.parametrize("body, match", [
    ("[sampling]\nmethod = \"random\"\nn = 2\nseed = 9223372036854775808\n[parameters]\n"
     "controller.kbar = { low = 0.1, high = 1.0 }\n",
     "sampling.seed holds the integer 9223372036854775808, outside the 64-bit range of a TOML "
     "integer [-9223372036854775808, 9223372036854775807]"),
    ("[parameters]\nplant.w_seed = [18446744073709551616]\n",
     "parameters.plant.w_seed holds the integer 18446744073709551616, outside the 64-bit"),
    ("[parameters]\ncontroller.kbar = [0.1]\n[study2]\n", "unknown key(s) ['study2']"),
])
def test_integers_beyond_toml_are_refused_where_the_file_is_read(tmp_path, body, match):
    path = _write(tmp_path / "s.toml", LIB + body)
    with pytest.raises(StudyError, match=re.escape(match)):
        Study.from_toml(path)


@pytest.mark.parametrize("extra, body, match", [
    ("batch_size = 1000001\n", KBAR, "study.batch_size must be an integer >= 0 and <= 1000000"),
    ("", KBAR + "[record]\ncolumns = [\"x1\"]\nevery = 21\n",
     "record.every must be an integer >= 1 and <= 20"),
    ("", "[sampling]\nmethod = \"lhs\"\nn = 3\nseed = -1\n[parameters]\n"
         "controller.kbar = { low = 0.1, high = 1.0 }\n",
     "sampling.seed must be an integer >= 0 and <= 9223372036854775807"),
])
def test_the_integers_of_a_study_are_bounded_when_it_is_loaded(tmp_path, extra, body, match):
    """record.every = 2**64 + 1 once wrapped to 1 in the compiled driver's long long."""
    path = _write(tmp_path / "s.toml", LIB.replace("step = 1e-3\n", "step = 1e-3\n" + extra)
                  + body)
    with pytest.raises(StudyError, match=re.escape(match)):
        Study.from_toml(path)


def test_the_largest_seed_is_a_seed(tmp_path):
    body = ("[sampling]\nmethod = \"random\"\nn = 4\nseed = 9223372036854775807\n[parameters]\n"
            "controller.kbar = { low = 0.1, high = 1.0 }\n")
    a = Study.from_toml(_write(tmp_path / "a.toml", LIB + body)).samples()
    b = Study.from_toml(_write(tmp_path / "b.toml", LIB + body)).samples()
    c = Study.from_toml(_write(tmp_path / "c.toml", LIB + body.replace(
        "9223372036854775807", "9223372036854775806"))).samples()
    assert a == b and a != c and all(0.1 <= s["controller.kbar"] <= 1.0 for s in a)


# ---------------------------------------------------------------------------
# 3. a full disk: never a recorded failure, always resumable


def _full_cache(monkeypatch):
    """Every temporary folder in the cache fails with ENOSPC (in this process and in the
    workers it forks)."""
    real = tempfile.mkdtemp
    root = str(cache.cache_root())

    def mkdtemp(*args, **kw):
        if str(kw.get("dir", "")).startswith(root):
            raise OSError(errno.ENOSPC, ENOSPC)
        return real(*args, **kw)

    monkeypatch.setattr(tempfile, "mkdtemp", mkdtemp)


@pytest.mark.parametrize("workers", [0, 2])
def test_a_full_cache_stops_the_study_and_resume_completes_it(tmp_path, built_fmus,
                                                              monkeypatch, workers):
    """A full cache disk once made every run a 'failed' row (exit 0, never retried)."""
    path = _fmu_study(tmp_path / "s.toml", built_fmus("fig56"), KBAR)
    out = tmp_path / "out"
    clear_runner_cache()  # a runner of this process would need no temporary folder
    with monkeypatch.context() as m:
        _full_cache(m)
        with pytest.raises(CacheError) as err:
            _run(path, out, workers=workers)
    tmp = cache.cache_root() / "tmp"
    assert str(err.value) == (
        f"the cache folder {str(tmp)!r} cannot be written: {ENOSPC} (ENOSPC); free space "
        f"there, or set TPSMC_CACHE_DIR to another folder of your own; 0 of 6 runs are "
        f"recorded in {str(out / 'runs.jsonl')!r}: complete the study with --resume once "
        f"this is fixed")
    assert read_jsonl(out / "runs.jsonl") == []  # no run recorded as failed
    res = _run(path, out, workers=workers, resume=True)
    rows = read_jsonl(out / "runs.jsonl")
    assert sorted(r["index"] for r in rows) == list(range(6))
    assert res.counts() == {"ok": 6, "failed": 0, "diverged": 0}


def test_a_full_cache_is_exit_2_on_the_command_line(tmp_path, built_fmus, monkeypatch,
                                                    capsys):
    path = _fmu_study(tmp_path / "s.toml", built_fmus("fig56"), KBAR)
    clear_runner_cache()
    _full_cache(monkeypatch)
    code = main(["sweep", str(path), "--out", str(tmp_path / "out"), "--workers", "0",
                 "--no-progress"])
    lines = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(lines) == 1
    assert lines[0].startswith("tpsmc sweep: error: the cache folder ") and \
        f"{ENOSPC} (ENOSPC)" in lines[0]


def test_a_full_output_disk_is_a_clear_error_and_resume_loses_nothing(tmp_path, monkeypatch,
                                                                      capsys):
    """A full output disk was an internal error; the row being appended may be cut short."""
    path = _write(tmp_path / "s.toml", LIB + KBAR)
    reference = {r["index"]: r for r in _run(path, tmp_path / "ref").rows}
    out = tmp_path / "out"
    real = os.write
    state = {"rows": 0, "fd": None}

    def write(fd, data):
        if fd == state["fd"] and state["rows"] >= 3:
            raise OSError(errno.ENOSPC, ENOSPC)
        if bytes(data[:8]) == b'{"index"':
            state["fd"] = fd
            state["rows"] += 1
            if state["rows"] == 3:  # the disk fills during the third row: a short write
                return real(fd, bytes(data[:len(data) // 2]))
        return real(fd, data)

    with monkeypatch.context() as m:
        m.setattr(os, "write", write)
        code = main(["sweep", str(path), "--out", str(out), "--workers", "0", "--batch-size",
                     "1", "--no-progress", "--no-plots"])
    lines = capsys.readouterr().err.strip().splitlines()
    runs = out / "runs.jsonl"
    assert code == 2 and lines == [
        f"tpsmc sweep: error: cannot write {str(runs)!r}: {ENOSPC} (ENOSPC); free space there "
        f"(or choose another output folder); 2 of 6 runs are recorded in {str(runs)!r}: "
        f"complete the study with --resume once this is fixed"]
    text = runs.read_bytes()
    assert text.endswith(b"\n") and len(text.splitlines()) == 2  # cut back to whole rows
    before = read_jsonl(runs)
    res = _run(path, out, resume=True)
    rows = read_jsonl(runs)
    assert rows[:2] == before and sorted(r["index"] for r in rows) == list(range(6))
    for r in res.rows:
        ref = reference[r["index"]]
        assert {k: v for k, v in r.items() if k not in ("elapsed", "sim_time", "worker")} == \
            {k: v for k, v in ref.items() if k not in ("elapsed", "sim_time", "worker")}


# ---------------------------------------------------------------------------
# 4. kill -9: no worker survives the study, no temporary folder outlives its owner


def _running(pid: int) -> bool:
    """Whether process ``pid`` runs (a zombie does not), from /proc."""
    try:
        text = Path(f"/proc/{pid}/stat").read_bytes()
    except OSError:
        return False
    return text.rpartition(b")")[2].split()[0] not in (b"Z", b"X")


@pytest.mark.skipif(not LINUX, reason="reads the process table in /proc")
def test_kill_9_of_a_study_leaves_no_worker_and_no_temporary_folder(tmp_path, built_fmus):
    """Workers of a killed study ran on for minutes (parent pid 1), and every study left
    one temporary FMU folder per worker in the cache."""
    own = tmp_path / "cache"
    own.mkdir(mode=0o700)
    env = dict(os.environ, TPSMC_CACHE_DIR=str(own))
    fmus = built_fmus("fig56")
    path = _fmu_study(tmp_path / "long.toml", fmus, """
    [sampling]
    method = "random"
    n = 400
    seed = 3
    [parameters]
    controller.kbar = { low = 0.01, high = 1.0 }
    """, stop_time=1.0)
    killed = []
    try:
        rows = kill_study_after_rows(path, tmp_path / "out", workers=2, rows=4, group=False,
                                     env=env, killed=killed)
        assert len(killed) == 2 and 4 <= len(rows) < 400
        wait_for(lambda: not any(map(_running, killed)), 30, "the workers to die with it")
    finally:
        for pid in killed:
            if _running(pid):
                os.kill(pid, 9)
    names = [p.name for p in (own / "tmp").iterdir()]
    owners = [int(re.search(r"\.([0-9]+)\.", n).group(1)) for n in names]
    assert sorted(owners) == sorted(killed)  # the killed workers could not remove theirs
    # the next study removes them, and its own workers remove theirs when they end
    small = _fmu_study(tmp_path / "small.toml", fmus, KBAR)
    proc = subprocess.run([PY, "-m", "tpsmc", "sweep", str(small), "--workers", "2", "--out",
                           str(tmp_path / "out2"), "--no-plots", "--no-progress"],
                          env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert list((own / "tmp").iterdir()) == []


@pytest.mark.skipif(os.name != "posix", reason="fork")
def test_without_prctl_a_worker_watches_its_parent(tmp_path):
    """The portable fallback: a thread of the worker ends it once its parent is gone."""
    script = textwrap.dedent("""
        import os, sys, time
        from tpsmc.sweep import execute
        r, w = os.pipe()
        pid = os.fork()
        if pid == 0:
            sys.platform = "darwin"  # no prctl here: the watch thread
            execute._die_with_parent(os.getppid(), poll=0.05)
            os.write(w, b"armed")
            time.sleep(120)
            os._exit(0)
        os.read(r, 5)
        print(pid, flush=True)
    """)
    proc = subprocess.run([PY, "-c", script], capture_output=True, text=True, timeout=60)
    child = int(proc.stdout)
    try:
        if LINUX:
            wait_for(lambda: not _running(child), 20, "the orphan to end")
        else:  # pragma: no cover
            wait_for(lambda: not cache._process_alive(child), 20, "the orphan to end")
    finally:
        if LINUX and _running(child):
            os.kill(child, 9)


def test_stale_temporary_folders_are_removed_only_when_their_owner_is_gone(tmp_path,
                                                                          monkeypatch):
    monkeypatch.setenv("TPSMC_CACHE_DIR", str(tmp_path / "c"))
    mine = cache.private_tempdir("fmus-")
    dead = subprocess.run([PY, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True).stdout.strip()
    gone = mine.parent / mine.name.replace(f".{os.getpid()}.", f".{dead}.")
    gone.mkdir()
    other_host = mine.parent / f"fmus-elsewhere.{dead}.abc"
    other_host.mkdir()
    unowned = mine.parent / "fmus-abc123"  # no owner in its name: kept
    unowned.mkdir()
    assert cache.remove_stale_tempdirs() == [gone]
    assert sorted(p.name for p in mine.parent.iterdir()) == sorted(
        [mine.name, other_host.name, unowned.name])


# ---------------------------------------------------------------------------
# 5. no command-line input ends as an internal error


def _study_file(tmp_path) -> str:
    return str(_write(tmp_path / "s.toml", LIB + KBAR))


HOSTILE_ARGV = [
    ["simulate", "--scenario", "fig56", "--engine", "library", "--set",
     "controller.kbar=" + "[" * 100_000 + "]" * 100_000],
    ["simulate", "--scenario", "fig56", "--engine", "library", "--set",
     "controller.kbar=" + "{\"a\": " * 20 + "1" + "}" * 20],
    ["simulate", "--scenario", "fig56", "--engine", "library", "--set",
     "controller.kbar=" + "9" * 100_000],
    ["simulate", "--scenario", "fig56", "--engine", "library", "--set", "x" * 100_000],
    ["simulate", "--scenario", "fig56", "--engine", "library", "--set", "x" * 100_000 + "=1"],
    ["simulate", "--scenario", "fig56", "--engine", "library", "--set", "\udcff=\udcff"],
    ["simulate", "--scenario", "fig56", "--engine", "library", "--set", "controller.kbar=NaN"],
    ["simulate", "--scenario", "fig56", "--engine", "library", "--set", "controller.kbar="],
    ["simulate", "--scenario", "fig56", "--engine", "x" * 100_000],
    ["simulate", "--scenario", "fig56", "--engine", "library", "--stop-time", "1e999"],
    ["simulate", "--scenario", "fig56", "--engine", "library", "--out", ""],
    ["simulate", "--scenario", "fig56", "--engine", "library", "--out", os.devnull],
    ["simulate", "--scenario", "x" * 100_000, "--engine", "library"],
    ["info", "x" * 100_000],
    ["build", "--scenario", "fig56", "--out", ""],
    ["sweep", "{study}", "--workers", "9" * 50_000],
    ["sweep", "{study}", "--workers", "100000"],
    ["sweep", "{study}", "--batch-size", "0"],
    ["sweep", "{study}", "--max-runs", "9" * 100],
    ["sweep", "{study}", "--max-steps", "99999999999999999999"],
    ["sweep", "{study}", "--scheduler", ""],
    ["sweep", "{study}", "--scheduler", "tcp://[::1"],
    ["sweep", "{study}", "--out", ""],
    ["sweep", "{study}", "--out", os.devnull, "--workers", "0"],
    ["sweep", "{study}", "--resume", "--out", "{tmp}/nothing"],
    ["sweep", "{binary}"],
    ["sweep", "{tmp}"],
    ["sweep", os.devnull],
    ["sweep", "x" * 100_000],
    ["sweep", "{study}", "--bogus", "x" * 100_000],
]


@pytest.mark.parametrize("argv", HOSTILE_ARGV, ids=lambda a: " ".join(a)[:60])
def test_hostile_command_lines_are_one_line_exit_2(tmp_path, capsys, argv):
    """--set with 100,000 nested brackets was a RecursionError ("internal error", exit 1);
    an address Dask cannot parse and an unusable --out folder were internal errors too."""
    (tmp_path / "binary.toml").write_bytes(bytes(range(256)))
    subs = {"{study}": _study_file(tmp_path), "{binary}": str(tmp_path / "binary.toml"),
            "{tmp}": str(tmp_path)}
    argv = [subs.get(a, a.replace("{tmp}", str(tmp_path))) for a in argv]
    if argv[0] == "sweep" and not any(a.startswith("--out") for a in argv):
        argv += ["--out", str(tmp_path / "out")]
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's refusal of an option
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2, err
    assert "internal error" not in err and "Traceback" not in err
    lines = [ln for ln in err.splitlines() if ln and not ln.startswith(("usage:", " "))]
    assert len(lines) == 1 and len(lines[0]) <= 400, lines
    if argv[0] == "sweep" and os.devnull not in argv:
        assert not (tmp_path / "out").exists()  # bad input: nothing written


# ---------------------------------------------------------------------------
# 6. cache entries are verified before they are used


def _corrupt_record(path: Path, change) -> None:
    doc = json.loads(path.read_text())
    change(doc["data"])
    path.write_text(json.dumps(doc))  # still JSON, the digest no longer matches


def test_a_corrupted_design_record_is_computed_again(tmp_path, monkeypatch, scenario_design):
    from tpsmc.cosim.closed_loop import closed_loop_start_values
    from tpsmc.sweep.execute import _cached_start_values

    monkeypatch.setenv("TPSMC_CACHE_DIR", str(tmp_path / "c"))
    sc = load_scenario("fig56")
    reference = closed_loop_start_values(sc, scenario_design("fig56"))
    logs = []
    assert _cached_start_values(sc, logs.append) == reference and len(logs) == 1
    assert _cached_start_values(sc, logs.append) == reference and len(logs) == 1  # cached
    [record] = (tmp_path / "c" / "designs").iterdir()

    def change(data):
        data[0][1] = 999.0

    _corrupt_record(record, change)
    assert _cached_start_values(sc, logs.append) == reference and len(logs) == 2  # again
    record.write_bytes(record.read_bytes()[:-7])  # cut short
    assert _cached_start_values(sc, logs.append) == reference and len(logs) == 3


def test_a_build_whose_start_values_do_not_match_is_built_again(tmp_path, monkeypatch,
                                                                scenario_design):
    from tpsmc.export.native import native_available
    from tpsmc.cosim.closed_loop import closed_loop_start_values
    from tpsmc.sweep.execute import _cached_build

    kind = "native" if native_available() else "pythonfmu"
    monkeypatch.setenv("TPSMC_CACHE_DIR", str(tmp_path / "c"))
    sc = load_scenario("fig56")
    reference = closed_loop_start_values(sc, scenario_design("fig56"))
    logs = []
    payload, start = _cached_build(sc, kind, logs.append)
    assert start == reference and sum("building" in m for m in logs) == 1
    [folder] = (tmp_path / "c" / "builds").iterdir()

    def change(data):
        data["start_values"][0][1] += 1.0

    _corrupt_record(folder / "build.json", change)
    again, start = _cached_build(sc, kind, logs.append)
    assert start == reference and sum("building" in m for m in logs) == 2
    _, start = _cached_build(sc, kind, logs.append)  # the rebuilt entry is used
    assert start == reference and sum("building" in m for m in logs) == 2


# ---------------------------------------------------------------------------
# 7. one name, two spellings


@pytest.mark.parametrize("body, name, first, second", [
    ("[parameters]\n\"controller.kbar\" = [0.1]\ncontroller.kbar = [0.2, 0.3]\n",
     "parameters", '"controller.kbar"', "controller.kbar"),
    ("[parameters]\n\"controller.kbar\" = [0.1]\n[parameters.controller]\nkbar = [0.2]\n",
     "parameters", '"controller.kbar"', "controller.kbar"),
    ("[parameters]\ncontroller.kbar = [0.2]\n\"controller.kbar\" = { values = [0.1] }\n",
     "parameters", "controller.kbar", '"controller.kbar"'),
    ("[fixed]\n\"plant.w_seed\" = 1\nplant.w_seed = 2\n[parameters]\ncontroller.kbar = [1]\n",
     "fixed", '"plant.w_seed"', "plant.w_seed"),
])
def test_a_parameter_spelled_twice_is_refused_naming_both(tmp_path, capsys, body, name,
                                                          first, second):
    """Quoted and dotted spellings of one name: one was silently dropped."""
    path = _write(tmp_path / "s.toml", LIB + body)
    dotted = second if "\"" not in second else first
    with pytest.raises(StudyError) as err:
        Study.from_toml(path)
    assert str(err.value).startswith(
        f"[{name}] gives {dotted.strip(chr(34))!r} twice: as {first} and as {second}")
    assert main(["sweep", str(path), "--out", str(tmp_path / "o")]) == 2
    assert not (tmp_path / "o").exists()


# ---------------------------------------------------------------------------
# 8. messages cut what they echo


BIG = "x" * 100_000


@pytest.mark.parametrize("text", [
    LIB.replace('name = "t"', f'name = "{BIG}"') + KBAR,
    LIB.replace('engine = "library"', f'engine = "{BIG}"') + KBAR,
    LIB + f"[fixed]\n\"plant.d1\" = \"{BIG}\"\n" + KBAR,
    LIB + f"[parameters]\ncontroller.kbar = {{ values = [1], {BIG} = 1 }}\n",
    LIB + f"[parameters]\n\"{BIG}\" = [1]\n",
    LIB + f"[sampling]\nmethod = \"{BIG}\"\n[parameters]\ncontroller.kbar = [1]\n",
    LIB + KBAR + f"[record]\ncolumns = [\"{BIG}\"]\n",
    LIB + f"[parameters]\n\"controller.{BIG}\" = [1]\n",
])
def test_a_message_cuts_the_input_it_echoes(tmp_path, text):
    """Messages echoed up to 100 KB of the study file."""
    path = _write(tmp_path / "s.toml", text)
    with pytest.raises(StudyError) as err:
        _run(path, tmp_path / "out")
    message = str(err.value)
    assert "x" * 61 not in message and re.search(r"xxx\.\.\.xxx.*\(1000[0-9][0-9] characters\)",
                                                 message), message[:2000]
    assert len(message) < 1000


def test_a_corrupt_row_is_shown_cut_when_resume_refuses_it(tmp_path):
    path = _write(tmp_path / "s.toml", LIB + KBAR)
    out = tmp_path / "out"
    _run(path, out)
    runs = out / "runs.jsonl"
    rows = runs.read_text().splitlines()
    runs.write_text("\n".join([rows[0], "{" + BIG] + rows[1:]) + "\n")
    with pytest.raises(StudyError) as err:
        _run(path, out, resume=True)
    assert "line 2 is corrupt" in str(err.value) and len(str(err.value)) < 400


# ---------------------------------------------------------------------------
# 9. what can be checked when the study is loaded is checked then


def test_record_columns_are_checked_before_the_fmus_are_built(tmp_path, monkeypatch):
    from tpsmc.sweep import execute

    def no_build(*args, **kw):
        raise AssertionError("the FMUs were prepared before the study was checked")

    monkeypatch.setattr(execute, "prepare_engine", no_build)
    path = _write(tmp_path / "s.toml", LIB.replace('engine = "library"', 'engine = "fmu"')
                  + KBAR + "[record]\ncolumns = [\"x1\", \"speed\"]\n")
    with pytest.raises(StudyError, match=r"record.columns \['speed'\] are not columns of the "
                                         r"closed loop"):
        _run(path, tmp_path / "out")


def test_load_time_checks_need_no_run(tmp_path, monkeypatch):
    """Every check that needs only the study file is made by Study.from_toml."""
    from tpsmc.sweep import execute

    monkeypatch.setattr(execute, "run_study", None)  # nothing may run
    for body, match in [
            (KBAR + "[record]\ncolumns = [\"x1\"]\nevery = 100\n", "record.every"),
            ("[parameters]\n\"controller.kbar\" = [1]\ncontroller.kbar = [2]\n", "twice"),
            ("[parameters]\ncontroller.kbar = [1]\n[metrics]\nstart_time = 1.0\n",
             "metrics.start_time = 1.0 s must be before study.stop_time = 0.02 s")]:
        with pytest.raises(StudyError, match=re.escape(match)):
            Study.from_toml(_write(tmp_path / "s.toml", LIB + body))
