"""Hostile input to the native FMUs' C code and to the archive reader.

* FMU state handles: our own C host (``tests/native_host/states.c``, FMI 2.0 and
  3.0, also under valgrind) hands the state functions the state of another unit,
  of another build, of another instance, a freed state, a pointer to zeros, an
  overwritten state and truncated, corrupt or foreign bytes: each call returns
  Error with a message naming the function, the process goes on, and what is
  right still works.  Serialized bytes whose contents are not a state an
  instance can be in are refused although their checksum (FNV-1a, recomputed
  here) matches.
* The FMI 3.0 get/set functions of every numeric type and Boolean (one macro in
  ``fmi3_glue.c``): the types without variables refuse any value reference.
* The C sources compile for every platform (zig): the hosts and the function
  table they share with the study driver (``tpsmc/native/fmi_host.h``).
* Zip bombs (entries that declare small sizes and inflate large, too many
  entries, a huge declared size, an archive that would decompress past the
  bound): refused with exit status 2 by ``tpsmc info`` and ``tpsmc simulate
  --fmus``, by the master, the study runners and the SSP reader, with the limit
  named, and nothing large written.
"""

import io
import re
import shutil
import struct
import subprocess
import tempfile
import zipfile
from pathlib import Path

import hosts
import numpy as np
import pytest

from fmu_cases import ERROR, NO_NATIVE, OK, make_instance, run_loop, status_of
from tpsmc.cosim import archive
from tpsmc.export import native as nb
from tpsmc.export import toolchain
from tpsmc.cli import main
from tpsmc.cosim.master import CoSimulation
from tpsmc.scenario import load_scenario

pytestmark = pytest.mark.skipif(not nb.native_available(), reason=NO_NATIVE)

# ---------------------------------------------------------------------------
# FMU state handles: tests/native_host/states.c

NOT_LIVE = "is not a live FMU state of instance '{}'"
OVERWRITTEN = re.escape("of instance 'controller' was overwritten: its header (magic number, "
                        "size, GUID) is not that of a state of TPSMC_Controller_native")
#: case -> (status, what the unit logged during the call: a regex, or None for nothing)
STATE_CASES = {
    "controller state to the plant": (ERROR, NOT_LIVE.format("plant") + ".*; refused unread$"),
    "state of another build": (ERROR, NOT_LIVE.format("controller")),
    "state of another instance": (ERROR, NOT_LIVE.format("twin")),
    "pointer to zeros": (ERROR, NOT_LIVE.format("controller")),
    "get into a pointer to zeros": (ERROR, r"GetFMUstate: \*FMUstate = 0x[0-9a-f]+ "
                                           + NOT_LIVE.format("controller")
                                           + r".*a pointer to NULL asks for a new state"),
    "size of the plant's state": (ERROR, r"SerializedFMUstateSize: FMUstate = .*"
                                         + NOT_LIVE.format("controller")),
    "serialize the plant's state": (ERROR, r"SerializeFMUstate: FMUstate = .*"
                                           + NOT_LIVE.format("controller")),
    "free the plant's state": (ERROR, r"FreeFMUstate: \*FMUstate = .*"
                                      + NOT_LIVE.format("controller") + ".*nothing was freed"),
    "the plant's state still works": (OK, None),
    "free": (OK, None),
    "free again": (ERROR, r"FreeFMUstate: .*" + NOT_LIVE.format("controller")
                          + ".*or it was freed.*nothing was freed"),
    "set after free": (ERROR, r"SetFMUstate: .*" + NOT_LIVE.format("controller")),
    "overwritten magic number": (ERROR, "SetFMUstate: FMUstate = .* " + OVERWRITTEN),
    "free an overwritten state": (OK, None),
    "header of another build": (ERROR, "SetFMUstate: FMUstate = .* " + OVERWRITTEN),
    "serialize an overwritten state": (ERROR, "SerializeFMUstate: .* " + OVERWRITTEN),
    "truncated bytes": (ERROR, r"DeSerializeFMUstate: (\d+) bytes given, a state of this FMU "
                               r"has \d+"),
    "one byte too many": (ERROR, r"DeSerializeFMUstate: \d+ bytes given, a state of this FMU "
                                 r"has \d+"),
    "a corrupt byte": (ERROR, "DeSerializeFMUstate: the bytes are a state of this FMU, but "
                              "corrupt: their checksum is [0-9a-f]{16}, the header says "
                              "[0-9a-f]{16}"),
    "the plant's bytes": (ERROR, r"DeSerializeFMUstate: \d+ bytes given, a state of this FMU "
                                 r"has \d+"),
    "another build's bytes": (ERROR, "DeSerializeFMUstate: the bytes are not a state of this "
                                     "FMU"),
    "zero bytes": (ERROR, "DeSerializeFMUstate: the bytes are not a state of this FMU"),
    "deserialize into a pointer to zeros": (ERROR, r"DeSerializeFMUstate: \*FMUstate = .*"
                                                   + NOT_LIVE.format("controller")),
    "no state was made": (OK, None),
    "deserialize": (OK, None),
    "deserialize into it again": (OK, None),
    "set": (OK, None),
    "get into it": (OK, None),
    "step": (OK, None),
    "free the deserialized state": (OK, None),
    "free the controller's state": (OK, None),
    "free NULL": (OK, None),
}


def _fmi3_names(pattern: str) -> str:
    """The FMI 3.0 spelling of the FMI 2.0 names in a pattern."""
    for a, b in (("DeSerializeFMUstate", "DeserializeFMUState"), ("FMUstate", "FMUState")):
        pattern = pattern.replace(a, b)
    return pattern


@pytest.fixture(scope="module")
def state_hosts(tmp_path_factory):
    """``{2: exe, 3: exe}``: tests/native_host/states.c for each FMI version."""
    d = tmp_path_factory.mktemp("states")
    return {v: hosts.compile_c_host("states.c", d / f"states{v}", defines=[f"TPSMC_FMI={v}"])
            for v in (2, 3)}


def _unit(unpacked):
    udir, md = unpacked
    libs = list(Path(udir, "binaries").rglob(f"{md.coSimulation.modelIdentifier}.so"))
    assert len(libs) == 1, libs
    return [str(libs[0]), md.guid]


@pytest.fixture(scope="module")
def state_args(native_extracted, native3_extracted):
    """The host's arguments per FMI version: fig34's controller and plant, fig12's
    controller (another build: another GUID)."""
    out = {}
    for version, ex in ((2, native_extracted), (3, native3_extracted)):
        a, b = ex("fig34"), ex("fig12")
        assert a["controller"][1].guid != b["controller"][1].guid
        out[version] = _unit(a["controller"]) + _unit(a["plant"]) + _unit(b["controller"])
    return out


def parse_cases(stdout: str) -> dict:
    """``{case: (status, [messages logged during the call])}`` of the host's output."""
    cases, logged = {}, []
    for line in stdout.splitlines():
        if line.startswith("log "):
            logged.append(line.split(": ", 1)[1])
        elif line.startswith("case "):
            name, status = re.fullmatch(r"case (.*): status (-?\d+)", line).groups()
            cases[name] = (int(status), logged)
            logged = []
    return cases


class TestStateHandles:
    @pytest.mark.parametrize("version", [2, 3])
    def test_each_hostile_handle_is_refused_and_the_host_goes_on(self, state_hosts, state_args,
                                                                 version):
        proc = subprocess.run([state_hosts[version], *state_args[version]], capture_output=True,
                              text=True, timeout=120)
        assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr
        assert proc.stdout.rstrip().endswith("survived")
        cases = parse_cases(proc.stdout)
        assert list(cases) == list(STATE_CASES)
        prefix = f"fmi{version}"
        for name, (status, pattern) in STATE_CASES.items():
            got, logged = cases[name]
            assert got == status, (name, got, logged)
            if pattern is None:
                assert logged == [], (name, logged)
                continue
            if version == 3:
                pattern = _fmi3_names(pattern)
            # one message: the unit, the function, why; nothing was read or freed
            assert len(logged) == 1, (name, logged)
            unit = "plant" if name == "controller state to the plant" else "controller"
            assert logged[0].startswith(f"{unit}: {prefix}"), logged
            assert re.search(pattern, logged[0]), (name, pattern, logged[0])
        truncated = re.search(r"(\d+) bytes given, a state of this FMU has (\d+)",
                              cases["truncated bytes"][1][0]).groups()
        assert int(truncated[0]) == int(truncated[1]) - 1

    @pytest.mark.parametrize("version", [2, 3])
    def test_no_invalid_read_write_or_free_under_valgrind(self, state_hosts, state_args,
                                                          version):
        if shutil.which("valgrind") is None:
            pytest.skip("valgrind is not installed")
        proc = subprocess.run(["valgrind", "--error-exitcode=99", "--leak-check=full",
                               "--errors-for-leak-kinds=definite,indirect", "-q",
                               state_hosts[version], *state_args[version]],
                              capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr[-4000:]
        assert proc.stdout.rstrip().endswith("survived")
        assert "Invalid" not in proc.stderr and "definitely lost" not in proc.stderr


# ---------------------------------------------------------------------------
# serialized states through FMPy: the contents are checked, the round trip is exact


def fnv1a(data: bytes) -> int:
    h = 0xcbf29ce484222325
    for b in data:
        h = ((h ^ b) * 0x100000001b3) & 0xFFFFFFFFFFFFFFFF
    return h


_LAYOUT = r"""
#include <stddef.h>
#include <stdio.h>
#include "tpsmc_native.h"
int main(void)
{
    printf("%zu %zu %zu\n", sizeof(ModelState), offsetof(ModelState, phase),
           offsetof(ModelState, h_state));
    return 0;
}
"""


def state_layout(unpacked, tmp_path):
    """``(sizeof(ModelState), offsetof phase, offsetof h_state)`` from the FMU's own sources."""
    src = Path(unpacked[0], "sources")
    prog = tmp_path / "layout.c"
    prog.write_text(_LAYOUT)
    exe = tmp_path / "layout"
    subprocess.run([nb.compiler(), "-std=c99", "-I", str(src), str(prog), "-o", str(exe)],
                   check=True, capture_output=True, text=True)
    return tuple(int(v) for v in subprocess.run([str(exe)], capture_output=True, text=True,
                                                check=True).stdout.split())


@pytest.fixture(scope="module", params=[2, 3])
def build(request, native_fmus, native3_fmus, native_extracted, native3_extracted):
    """``(BuildResult, extracted)`` of fig34, FMI 2.0 and 3.0."""
    if request.param == 2:
        return native_fmus("fig34"), native_extracted("fig34")
    return native3_fmus("fig34"), native3_extracted("fig34")


class TestSerializedStates:
    def test_a_state_with_a_matching_checksum_but_impossible_contents_is_refused(
            self, build, tmp_path):
        res, ex = build
        c = make_instance(res, ex, "controller", "crafted").init()
        assert c.step(0.0, 1e-3) == OK
        blob = bytearray(c.fmu.serializeFMUstate(c.fmu.getFMUstate()))
        size, phase_at, h_state_at = state_layout(ex["controller"], tmp_path)
        header = len(blob) - size
        assert struct.unpack_from("<Q", blob, 16)[0] == fnv1a(bytes(blob[header:]))
        assert struct.unpack_from("<i", blob, header + phase_at)[0] == 2  # step complete
        for at, value, name in ((phase_at, 99, "phase"), (phase_at, -1, "phase"),
                                (h_state_at, 7, "h_state")):
            bad = bytearray(blob)
            struct.pack_into("<i", bad, header + at, value)
            struct.pack_into("<Q", bad, 16, fnv1a(bytes(bad[header:])))
            assert status_of(c.fmu.deSerializeFMUstate, bytes(bad)) == ERROR
            assert c.errors()[-1].endswith(f"the state is not one an instance can be in: "
                                           f"{name} = {value}")
        # the instance is untouched and the true bytes still restore
        c.fmu.setFMUstate(c.fmu.deSerializeFMUstate(bytes(blob)))
        assert c.step(1e-3, 1e-3) == OK
        c.close()

    def test_serialize_deserialize_round_trip_is_bit_for_bit(self, build):
        res, ex = build
        h = load_scenario("fig34").step
        c = make_instance(res, ex, "controller", "rt_c").init()
        p = make_instance(res, ex, "plant", "rt_p").init()
        run_loop(c, p, h, 0, 99)
        assert c.step(99 * h, h) == OK and p.step(99 * h, h) == OK
        states = [u.fmu.getFMUstate() for u in (c, p)]
        blobs = [u.fmu.serializeFMUstate(s) for u, s in zip((c, p), states)]
        first = run_loop(c, p, h, 100, 160)
        for u, blob in zip((c, p), blobs):
            again = u.fmu.deSerializeFMUstate(blob)
            assert u.fmu.serializeFMUstate(again) == blob  # the same bytes back
            u.fmu.setFMUstate(again)
            u.fmu.freeFMUstate(again)
        second = run_loop(c, p, h, 100, 160)
        assert first.tobytes() == second.tobytes()
        for u, s in zip((c, p), states):
            u.fmu.freeFMUstate(s)
            u.close()


# ---------------------------------------------------------------------------
# the FMI 3.0 get/set functions (one macro over the FMI 3.0 types)

NO_VARIABLE_TYPES = ["Float32", "Int8", "UInt8", "Int16", "UInt16", "UInt32", "Int64", "UInt64"]


class TestFmi3Accessors:
    @pytest.mark.parametrize("fmi_type", NO_VARIABLE_TYPES)
    def test_a_type_without_variables_refuses_every_value_reference(self, native3_fmus,
                                                                    native3_extracted,
                                                                    fmi_type):
        c = make_instance(native3_fmus("fig34"), native3_extracted("fig34"), "controller",
                          f"t_{fmi_type}")
        s = c.fmu.slave
        vr = c.md.modelVariables[0].valueReference
        # nothing asked: OK, even before initialization
        assert getattr(s, f"get{fmi_type}")([], nValues=0) == []
        assert status_of(getattr(s, f"set{fmi_type}"), [], []) == OK
        assert status_of(getattr(s, f"get{fmi_type}"), [vr]) == ERROR
        assert status_of(getattr(s, f"set{fmi_type}"), [vr], [1]) == ERROR
        assert c.errors()[-2:] == [
            f"controller: fmi3{op}{fmi_type}: unknown {fmi_type} value reference {vr} (this "
            f"FMU has no {fmi_type} variables)" for op in ("Get", "Set")]
        c.fmu.freeInstance()

    def test_the_types_with_variables_keep_their_values_and_checks(self, native3a_fmus,
                                                                   native3a_extracted):
        # the array layout: C is one Float64 array of 3, set and read whole
        c = make_instance(native3a_fmus("fig34"), native3a_extracted("fig34"), "controller",
                          "t_typed")
        s = c.fmu.slave
        vr = {v.name: v.valueReference for v in c.md.modelVariables}
        assert status_of(s.getFloat64, [vr["kbar"]]) == ERROR  # not in Instantiated
        assert c.errors()[-1] == "controller: fmi3GetFloat64 is not allowed in state Instantiated"
        s.enterInitializationMode(startTime=0.0)
        s.setInt32([vr["surface"], vr["adaptation"]], [0, 2])
        assert s.getInt32([vr["adaptation"], vr["surface"]]) == [2, 0]
        weird = [5e-324, -0.0, 1.2345678901234567e300]
        s.setFloat64([vr["C"]], weird)
        got = s.getFloat64([vr["C"], vr["time"]], nValues=4)
        assert np.array(got[:3]).tobytes() == np.array(weird).tobytes() and got[3] == 0.0
        assert status_of(s.getBoolean, [vr["surface"]]) == ERROR
        assert c.errors()[-1] == (f"controller: fmi3GetBoolean: unknown Boolean value "
                                  f"reference {vr['surface']}")
        assert status_of(s.setInt32, [vr["C"]], [1]) == ERROR
        assert c.errors()[-1] == f"controller: fmi3SetInt32: unknown Int32 value reference {vr['C']}"
        assert status_of(s.setFloat64, [vr["time"]], [1.0]) == ERROR
        assert "time (value reference" in c.errors()[-1]
        c.fmu.freeInstance()


# ---------------------------------------------------------------------------
# the C sources on every platform (zig)

CROSS = ["x86_64-windows-gnu", "aarch64-linux-gnu", "x86_64-macos", "aarch64-macos"]


class TestEveryPlatform:
    @pytest.mark.parametrize("target", CROSS)
    def test_the_c_hosts_and_their_function_table_compile(self, target, tmp_path):
        if not toolchain.cross_available():
            pytest.skip("the cross compiler is not installed (pip install ziglang)")
        exe = ".exe" if "windows" in target else ""
        for v in (2, 3):
            out = hosts.compile_c_host("states.c", tmp_path / f"states{v}{exe}", target=target,
                                       defines=[f"TPSMC_FMI={v}"])
            assert out.stat().st_size > 0
        assert hosts.compile_c_host("host3.c", tmp_path / f"host3{exe}", target=target).is_file()


# ---------------------------------------------------------------------------
# zip bombs


def _zip(entries: dict, compression=zipfile.ZIP_DEFLATED) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression) as zf:
        for name, data in entries.items():
            zf.writestr(name, data)
    return buf.getvalue()


def declare_size(data: bytes, member: str, size: int) -> bytes:
    """The zip ``data`` with the uncompressed size of ``member`` set to ``size`` in its
    local header and in the central directory (the data left as it is)."""
    out, name = bytearray(data), member.encode()
    for sig, name_len_at, name_at, size_at in ((b"PK\x01\x02", 28, 46, 24),
                                               (b"PK\x03\x04", 26, 30, 22)):
        at = out.find(sig)
        while at >= 0:
            n = struct.unpack_from("<H", out, at + name_len_at)[0]
            if out[at + name_at:at + name_at + n] == name:
                struct.pack_into("<I", out, at + size_at, size)
            at = out.find(sig, at + 4)
    return bytes(out)


BIG = 64 * 2**20  # what a bomb entry inflates to


@pytest.fixture(scope="module")
def bombs(tmp_path_factory, native_fmus):
    """name -> (path, message regex) of FMUs that are zip bombs, each with the model
    description of fig34's native plant."""
    d = tmp_path_factory.mktemp("bombs")
    good = zipfile.ZipFile(native_fmus("fig34").plant_fmu)
    files = {n: good.read(n) for n in good.namelist()}
    out = {}

    def write(name, data, match):
        (d / name).write_bytes(data)
        out[name] = (d / name, match)

    lying = declare_size(_zip({**files, "resources/bomb.bin": bytes(BIG)}),
                         "resources/bomb.bin", 1000)
    write("lying.fmu", lying, r"the entry 'resources/bomb.bin' cannot be read \(BadZipFile: "
                              r"Bad CRC-32 for file 'resources/bomb.bin'\): its data does not "
                              r"match its declared size \(1000 bytes\) and checksum")
    many = _zip({**files, **{f"resources/{k}.txt": b"" for k in range(archive.MAX_ENTRIES)}},
                zipfile.ZIP_STORED)
    write("many.fmu", many, rf"has {archive.MAX_ENTRIES + len(files)} entries, more than the "
                            rf"{archive.MAX_ENTRIES} tpsmc opens in one archive "
                            rf"\(tpsmc.cosim.archive.MAX_ENTRIES\)")
    huge = declare_size(_zip({**files, "resources/huge.bin": b"x"}), "resources/huge.bin",
                        0xFFFFFFF0)
    write("huge.fmu", huge, rf"its entries declare {0xFFFFFFF0 + sum(map(len, files.values()))} "
                            rf"bytes decompressed, more than the {archive.MAX_ARCHIVE_BYTES} "
                            rf"bytes tpsmc reads or extracts from one archive "
                            rf"\(tpsmc.cosim.archive.MAX_ARCHIVE_BYTES\); refused before anything "
                            rf"is extracted")
    md = files["modelDescription.xml"]
    write("md_lies.fmu", declare_size(_zip({"modelDescription.xml": md + bytes(BIG)}),
                                      "modelDescription.xml", len(md)),
          r"the entry 'modelDescription.xml' cannot be read \(BadZipFile: Bad CRC-32")
    return out


def grown(folder: Path, before: dict) -> int:
    """Bytes of the files under ``folder`` that are not in ``before`` (or changed size)."""
    return sum(p.stat().st_size for p in folder.rglob("*")
               if p.is_file() and before.get(p) != p.stat().st_size)


def sizes(folder: Path) -> dict:
    return {p: p.stat().st_size for p in folder.rglob("*") if p.is_file()}


@pytest.fixture
def private_tmp(tmp_path, monkeypatch):
    """Temporary folders of this process inside ``tmp_path`` (what an extraction writes is
    seen there)."""
    d = tmp_path / "tmp"
    d.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(d))
    return d


BOMBS = ["lying.fmu", "many.fmu", "huge.fmu", "md_lies.fmu"]


class TestArchiveBounds:
    @pytest.mark.parametrize("bomb", BOMBS)
    def test_info_refuses_a_zip_bomb(self, bombs, bomb, tmp_path, private_tmp, capsys):
        path, match = bombs[bomb]
        before = sizes(tmp_path)
        code = main(["info", str(path)])
        err = capsys.readouterr().err
        assert code == 2, err
        assert err.startswith("tpsmc info: error: FMU ") and len(err.splitlines()) == 1, err
        assert re.search(match, err), err
        assert grown(tmp_path, before) == 0

    @pytest.mark.parametrize("engine", ["master", "ssp", "container"])
    @pytest.mark.parametrize("bomb", BOMBS)
    def test_simulate_refuses_a_zip_bomb(self, bombs, bomb, engine, native_fmus, tmp_path,
                                         private_tmp, capsys):
        d = tmp_path / "fmus"
        d.mkdir()
        (d / "TPSMC_Controller.fmu").write_bytes(native_fmus("fig34").controller_fmu.read_bytes())
        (d / "TPSMC_Plant.fmu").write_bytes(bombs[bomb][0].read_bytes())
        before = sizes(tmp_path)
        code = main(["simulate", "--scenario", "fig34", "--fmus", str(d), "--engine", engine,
                     "--out", str(tmp_path / "o"), "--stop-time", "0.01", "--no-plot"])
        err = capsys.readouterr().err
        assert code == 2, err
        assert len(err.splitlines()) == 1 and "Traceback" not in err
        assert re.search(bombs[bomb][1], err), err
        assert grown(tmp_path, before) == 0

    @pytest.mark.parametrize("bomb", BOMBS)
    def test_every_reader_refuses_a_zip_bomb(self, bombs, bomb, tmp_path, private_tmp):
        from tpsmc.sweep.runners import extract_fmu

        path, match = bombs[bomb]
        before = sizes(tmp_path)
        with pytest.raises(archive.ArchiveError, match=match):
            CoSimulation({"p": path}, step=1e-3)
        with pytest.raises(archive.ArchiveError, match=match):
            archive.read_entries(path)
        # a study worker extracts the FMU's bytes
        with pytest.raises(archive.ArchiveError, match=match):
            extract_fmu(path.read_bytes(), tmp_path / "worker")
        assert not (tmp_path / "worker").exists()
        assert grown(tmp_path, before) == 0

    def test_an_ssp_whose_fmu_is_a_bomb_is_refused(self, bombs, native_fmus, tmp_path,
                                                   private_tmp, capsys):
        from tpsmc.cosim.ssp import export_ssp, simulate_ssp

        ssp = export_ssp(tmp_path / "s.ssp", {"p": native_fmus("fig34").plant_fmu})
        files = {n: zipfile.ZipFile(ssp).read(n) for n in zipfile.ZipFile(ssp).namelist()}
        nested = [n for n in files if n.endswith(".fmu")]
        assert len(nested) == 1
        files[nested[0]] = bombs["lying.fmu"][0].read_bytes()
        ssp.write_bytes(_zip(files, zipfile.ZIP_STORED))
        before = sizes(tmp_path)
        match = (rf"SSP '{re.escape(str(ssp))}', component 'p' \({nested[0]}\): the entry "
                 rf"'resources/bomb.bin' cannot be read \(BadZipFile: Bad CRC-32")
        with pytest.raises(archive.ArchiveError, match=match):
            simulate_ssp(ssp, step=1e-3, stop_time=0.01)
        assert main(["info", str(ssp)]) == 2
        assert re.search(match, capsys.readouterr().err)
        assert grown(tmp_path, before) == 0

    def test_extraction_counts_what_it_writes_and_removes_it_when_it_stops(
            self, tmp_path, monkeypatch):
        """Declared sizes can lie: with the listing check out of the way, the count while
        extracting stops at the bound and the files written are removed again."""
        data = _zip({"a.txt": b"a", "sub/dir/b.bin": bytes(8 * 2**20), "c.txt": b"c"})
        monkeypatch.setattr(archive, "MAX_ARCHIVE_BYTES", 2**20)
        with pytest.raises(archive.ArchiveError, match=r"the FMU \(\d+ bytes\): its entries "
                                                       r"declare 8388610 bytes decompressed, "
                                                       r"more than the 1048576 bytes"):
            archive.extract(data, tmp_path / "x")
        monkeypatch.setattr(archive, "_check_listing", lambda zf, where: None)
        (tmp_path / "kept").mkdir()
        (tmp_path / "kept" / "mine.txt").write_text("the user's")
        with pytest.raises(archive.ArchiveError, match=r"decompresses to more than the 1048576 "
                                                       r"bytes tpsmc reads or extracts from one "
                                                       r"archive \(tpsmc.cosim.archive."
                                                       r"MAX_ARCHIVE_BYTES\), at the entry "
                                                       r"'sub/dir/b.bin'"):
            archive.extract(data, tmp_path / "kept")
        assert sorted(p.name for p in (tmp_path / "kept").rglob("*")) == ["mine.txt"]
        assert (tmp_path / "kept" / "mine.txt").read_text() == "the user's"

    def test_the_entry_count_is_read_before_the_listing(self, bombs, monkeypatch):
        def no_listing(*args, **kwargs):
            raise AssertionError("the listing was read")

        monkeypatch.setattr(archive.zipfile, "ZipFile", no_listing)
        path, match = bombs["many.fmu"]
        with pytest.raises(archive.ArchiveError, match=match):
            archive.read_model_description(path)

    def test_an_archive_within_the_bounds_extracts_exactly(self, native_fmus, tmp_path):
        fmu = native_fmus("fig34").controller_fmu
        out = archive.extract(fmu, tmp_path / "x")
        with zipfile.ZipFile(fmu) as zf:
            want = {i.filename: zf.read(i) for i in zf.infolist() if not i.is_dir()}
        got = {str(p.relative_to(out).as_posix()): p.read_bytes()
               for p in out.rglob("*") if p.is_file()}
        assert got == want
        assert archive.read_entries(fmu) == want
