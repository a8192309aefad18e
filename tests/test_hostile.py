"""Hostile input (issue 14): no silent wrong result, no traceback, no runaway.

Each case feeds the tool what a hostile or careless user would and asserts the
exit status (2 for bad input), the message, and that nothing was written outside
the output folder (a listing of the parent folder, with sizes and modification
times, compared before and after).  The references are the FMI types' ranges
(FMI 2.0: an Integer is a 32-bit ``int``), the limits the modules declare
(:data:`tpsmc.simulate.MAX_STEPS`, :data:`tpsmc.tp.MAX_GRID_POINTS`) and the zip
format.
"""

import re
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from tpsmc import archive
from tpsmc.cli import main
from tpsmc.cosim import CoSimulation, ConfigurationError, SystemVariables
from tpsmc.scenario import ScenarioError, load_scenario

INT32 = r"must be an integer in the 32-bit range of an FMI Integer \[-2147483648, 2147483647\]"


def listing(folder: Path) -> dict:
    """``{relative path: (size, mtime_ns)}`` of everything under ``folder``."""
    return {str(p.relative_to(folder)): (p.stat().st_size if p.is_file() else -1,
                                         p.stat().st_mtime_ns)
            for p in sorted(folder.rglob("*"))}


def run_cli(argv, capsys):
    code = main([str(a) for a in argv])
    out = capsys.readouterr()
    assert "Traceback" not in out.err
    return code, out.err


@pytest.fixture(scope="module")
def fmu_dir(built_fmus):
    """The PythonFMU units of fig34 (one folder: TPSMC_Controller.fmu, TPSMC_Plant.fmu)."""
    return built_fmus("fig34").out_dir


def fig34_toml(tmp_path, **replace) -> Path:
    """fig34 as a scenario file, with top-level or ``[tp]`` lines replaced."""
    text = load_scenario("fig34").to_toml()
    for key, value in replace.items():
        text, n = re.subn(rf"(?m)^{key} = .*$", f"{key} = {value}", text)
        assert n == 1, key
    path = tmp_path / "scen.toml"
    path.write_text(text)
    return path


# ---------------------------------------------------------------------------
# 5. every FMU and SSP reader: one clear error, exit 2


def _bad_archives(folder: Path, good_fmu: Path) -> dict:
    """name -> (path, message regex) of broken FMUs and SSPs."""
    md = zipfile.ZipFile(good_fmu).read("modelDescription.xml")
    out = {}

    def zip_of(name, members):
        p = folder / name
        with zipfile.ZipFile(p, "w") as zf:
            for member, data in members.items():
                zf.writestr(member, data)
        return p

    (folder / "empty.fmu").write_bytes(b"")
    out["empty"] = (folder / "empty.fmu", r"is not a zip archive \(an empty file\)")
    (folder / "text.fmu").write_text("not a zip")
    out["text"] = (folder / "text.fmu", r"is not a zip archive \(File is not a zip file\)")
    out["no md"] = (zip_of("nomd.fmu", {"a.txt": "x"}), r"has no modelDescription.xml")
    out["truncated xml"] = (zip_of("trunc.fmu", {"modelDescription.xml": md[:len(md) // 2]}),
                            r"modelDescription.xml is not well-formed XML")
    out["no version"] = (zip_of("nover.fmu", {"modelDescription.xml":
                                              md.replace(b'fmiVersion="2.0"', b"")}),
                         r"modelDescription.xml has no fmiVersion attribute")
    out["absolute"] = (zip_of("abs.fmu", {"modelDescription.xml": md, "/tmp/x_evil": "x"}),
                       r"the entry '/tmp/x_evil' is not allowed")
    out["dotdot"] = (zip_of("dotdot.fmu", {"modelDescription.xml": md, "../x_evil": "x"}),
                     r"the entry '../x_evil' is not allowed")
    out["ssp no ssd"] = (zip_of("nossd.ssp", {"a.txt": "x"}), r"has no SystemStructure.ssd")
    (folder / "text.ssp").write_text("junk")
    out["ssp text"] = (folder / "text.ssp", r"SSP .* is not a zip archive")
    out["ssp truncated"] = (zip_of("trunc.ssp", {"SystemStructure.ssd": "<?xml version='1.0'?>"
                                                 "<ssd:Sys"}),
                            r"SystemStructure.ssd is not well-formed XML")
    return out


@pytest.mark.parametrize("case", ["empty", "text", "no md", "truncated xml", "no version",
                                  "absolute", "dotdot", "ssp no ssd", "ssp text",
                                  "ssp truncated"])
def test_info_on_a_broken_archive_is_a_clear_error(fmu_dir, tmp_path, capsys, case):
    work = tmp_path / "work"
    work.mkdir()
    path, match = _bad_archives(work, fmu_dir / "TPSMC_Plant.fmu")[case]
    before = listing(tmp_path)
    code, err = run_cli(["info", path], capsys)
    assert code == 2
    assert re.search(match, err), err
    assert err.startswith("tpsmc info: error: ") and len(err.splitlines()) == 1
    assert listing(tmp_path) == before


@pytest.mark.parametrize("engine", ["master", "ssp", "container"])
@pytest.mark.parametrize("case", ["empty", "no md", "truncated xml", "no version", "dotdot"])
def test_simulate_fmus_with_a_broken_fmu_is_a_clear_error(fmu_dir, tmp_path, capsys, case,
                                                          engine):
    d = tmp_path / "fmus"
    d.mkdir()
    path, match = _bad_archives(tmp_path, fmu_dir / "TPSMC_Plant.fmu")[case]
    path.rename(d / "TPSMC_Controller.fmu")
    (d / "TPSMC_Plant.fmu").write_bytes((fmu_dir / "TPSMC_Plant.fmu").read_bytes())
    before = listing(tmp_path)
    code, err = run_cli(["simulate", "--scenario", "fig34", "--fmus", d, "--engine", engine,
                         "--out", tmp_path / "o", "--stop-time", "0.01", "--no-plot"], capsys)
    assert code == 2 and re.search(match, err), err
    assert set(listing(tmp_path)) - set(before) <= {"o"}  # the output folder, empty
    assert not list((tmp_path / "o").iterdir())


def test_the_master_refuses_a_bad_entry_before_extracting(fmu_dir, tmp_path):
    work = tmp_path / "deep" / "er"
    work.mkdir(parents=True)
    for case in ("absolute", "dotdot", "no md", "empty"):
        path, match = _bad_archives(work, fmu_dir / "TPSMC_Plant.fmu")[case]
        before = listing(tmp_path)
        with pytest.raises(archive.ArchiveError, match=match):
            CoSimulation({"p": path}, step=1e-3)
        assert listing(tmp_path) == before
    assert not Path("/tmp/x_evil").exists()


@pytest.mark.parametrize("name, ok", [
    ("a/b", True), ("resources/x.fmu", True), ("a/b/", True), ("a..b", True),
    ("../b", False), ("/b", False), ("C:b", False), ("a\\b", False), ("a/../b", False),
    ("", False), ("a\0b", False),
])
def test_check_entry_name(name, ok):
    if ok:
        archive.check_entry_name(name, "FMU 'x'")
    else:
        with pytest.raises(archive.ArchiveError, match="is not allowed"):
            archive.check_entry_name(name, "FMU 'x'")
