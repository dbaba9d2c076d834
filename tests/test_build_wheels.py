"""scripts/build_wheels.py: a slimmed wheel is a valid wheel that pip installs, without the dropped
files and requirements; markers and extras are evaluated for the target Python. No network."""

from __future__ import annotations

import base64
import csv
import email.parser
import hashlib
import importlib.util
import io
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "build_wheels.py"


@pytest.fixture(scope="module")
def bw():
    spec = importlib.util.spec_from_file_location("build_wheels", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def make_wheel(folder: Path) -> Path:
    info = "fakepkg-1.0.dist-info/"
    metadata = (
        b"Metadata-Version: 2.1\nName: fakepkg\nVersion: 1.0\nRequires-Dist: numpy\nRequires-Dist: labmaze>=1 ; python_version >= '3'\n\n"
    )
    files = {
        "fakepkg/__init__.py": b"VALUE = 41 + 1\n",
        "fakepkg/data/big.bin": bytes(range(256)) * 64,
        "docs/notes.md": b"# not code\n",
        info + "METADATA": metadata,
        info + "WHEEL": b"Wheel-Version: 1.0\nGenerator: test\nRoot-Is-Purelib: true\nTag: py3-none-any\n",
        info + "top_level.txt": b"docs\nfakepkg\n",
    }
    rows = []
    path = folder / "fakepkg-1.0-py3-none-any.whl"
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
        for name, data in files.items():
            z.writestr(name, data)
            digest = base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b"=").decode()
            rows.append([name, f"sha256={digest}", str(len(data))])
        buf = io.StringIO()
        csv.writer(buf, lineterminator="\n").writerows([*rows, [info + "RECORD", "", ""]])
        z.writestr(info + "RECORD", buf.getvalue())
    return path


def test_slimmed_wheel_is_valid_and_installs(bw, tmp_path):
    src = make_wheel(tmp_path)
    bw.check_record(src)
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    slim = bw.slim_wheel(src, out_dir, ("fakepkg/data/", "docs/"), ("labmaze",))
    assert slim.name == "fakepkg-1.0+slim-py3-none-any.whl"
    bw.check_record(slim)
    with zipfile.ZipFile(slim) as z:
        names = set(z.namelist())
        meta = email.parser.Parser().parsestr(z.read("fakepkg-1.0+slim.dist-info/METADATA").decode())
        top = z.read("fakepkg-1.0+slim.dist-info/top_level.txt").decode().split()
    assert not any(n.startswith(("fakepkg/data/", "docs/", "fakepkg-1.0.dist-info/")) for n in names)
    assert meta["Version"] == "1.0+slim"
    assert meta.get_all("Requires-Dist") == ["numpy"]
    assert top == ["fakepkg"]

    target = tmp_path / "site"
    cmd = [sys.executable, "-m", "pip", "install", "--quiet", "--no-index", "--no-deps", "--target", str(target), str(slim)]
    subprocess.run(cmd, check=True)
    probe = "import importlib.metadata as m, fakepkg; print(fakepkg.VALUE, m.version('fakepkg'), fakepkg.__file__)"
    got = subprocess.run(
        [sys.executable, "-c", probe], check=True, capture_output=True, text=True, env={"PYTHONPATH": str(target)}, cwd=tmp_path
    )
    value, version, where = got.stdout.split()
    assert (value, version) == ("42", "1.0+slim") and where.startswith(str(target))
    assert not (target / "fakepkg" / "data").exists() and not (target / "docs").exists()


def test_check_record_rejects_a_changed_file(bw, tmp_path):
    src = make_wheel(tmp_path)
    bad = tmp_path / "bad-1.0-py3-none-any.whl"
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(bad, "w") as zout:
        for info in zin.infolist():
            data = zin.read(info)
            zout.writestr(info, b"VALUE = 0\n" if info.filename == "fakepkg/__init__.py" else data)
    with pytest.raises(SystemExit, match="RECORD hash of fakepkg/__init__.py"):
        bw.check_record(bad)


def test_requirements_follow_markers_and_extras(bw):
    meta = email.parser.Parser().parsestr(
        "Name: x\nVersion: 1\n"
        "Requires-Dist: numpy>=1\n"
        "Requires-Dist: daqp>=0.8 ; extra == 'daqp'\n"
        "Requires-Dist: osqp ; extra == 'osqp'\n"
        "Requires-Dist: tomli ; python_version < '3.11'\n"
        "Requires-Dist: pywin32 ; sys_platform == 'win32'\n"
    )
    env = {"python_version": "3.12", "python_full_version": "3.12.0", "sys_platform": "linux", "platform_system": "Linux"}
    env |= {"platform_machine": "x86_64", "os_name": "posix", "implementation_name": "cpython", "platform_python_implementation": "CPython"}
    env |= {"platform_release": "", "platform_version": "", "implementation_version": "3.12"}
    assert [r.name for r in bw.requirements_of(meta, set(), env)] == ["numpy"]
    assert [r.name for r in bw.requirements_of(meta, {"daqp"}, env)] == ["numpy", "daqp"]
    assert [r.name for r in bw.requirements_of(meta, set(), env | {"python_version": "3.10"})] == ["numpy", "tomli"]
