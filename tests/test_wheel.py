"""The wheel, installed into a fresh venv outside the repository, is the whole program.

The wheel is built from a copy of the source tree (so a stale ``build/`` folder
in the checkout cannot leak into it and the build writes nothing into the
checkout) and installed for real, with pip, into a new venv.  Only its
dependencies are borrowed: a ``.pth`` file in the new venv puts the project
venv's site-packages on ``sys.path`` after the venv's own, so MuJoCo, numba
and Rerun are not downloaded and installed again.  A ``.pth`` line only adds a
folder; the editable install's finder in that folder is not run, and the
assertions below check that ``telerecon`` is imported from the new venv.
"""

from __future__ import annotations

import importlib.metadata
import json
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

pytestmark = pytest.mark.process

REPO = Path(__file__).resolve().parents[1]
PRESETS = {"ideal", "disturbance", "uncertainty", "uncertainty_disturbance", "delays", "compare"}


def _check(cmd, **kw):
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=600, **kw)
    assert out.returncode == 0, f"{cmd}\nstdout:\n{out.stdout}\nstderr:\n{out.stderr}"
    return out


def _env() -> dict[str, str]:
    return {k: v for k, v in os.environ.items()
            if k not in ("PYTHONPATH", "PYTHONHOME", "PYTHONSTARTUP", "DISPLAY",
                         "WAYLAND_DISPLAY")}


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    shutil.copytree(REPO, src, ignore=shutil.ignore_patterns(
        ".venv", ".git", "build", "dist", "*.egg-info", "__pycache__", ".pytest_cache",
        ".ruff_cache", "recordings", "results", "notes", "docs"))
    cmd = [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp / "dist")]
    # pyproject.toml needs setuptools>=77; without it here, pip fetches it for an isolated build
    if int(importlib.metadata.version("setuptools").split(".")[0]) >= 77:
        cmd.append("--no-build-isolation")
    _check([*cmd, str(src)], cwd=tmp)
    (whl,) = (tmp / "dist").glob("telerecon-*.whl")
    return whl


@pytest.fixture(scope="module")
def venv(wheel, tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("venv") / "venv"
    _check([sys.executable, "-m", "venv", "--without-pip", str(root)])
    py = root / "bin" / "python"
    _check([sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps",
            "--no-index", "-q", str(wheel)], env=_env())
    site = _check([str(py), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
                  env=_env()).stdout.strip()
    deps = {sysconfig.get_path("purelib"), sysconfig.get_path("platlib")}
    (Path(site) / "_telerecon_test_deps.pth").write_text("\n".join(sorted(deps)) + "\n")
    return root


@pytest.fixture(scope="module")
def shadowing_dir(tmp_path_factory) -> Path:
    """A working directory whose own assets/, robot/ and local/ would shadow bare imports."""
    cwd = tmp_path_factory.mktemp("user_project")
    for name in ("assets", "robot", "local"):
        (cwd / name).mkdir()
    (cwd / "assets" / "__init__.py").write_text(
        'def asset_path(*args):\n    raise SystemExit("shadowed")\n')
    (cwd / "robot" / "__init__.py").write_text('raise SystemExit("shadowed robot")\n')
    (cwd / "local" / "__init__.py").write_text('raise SystemExit("shadowed local")\n')
    (cwd / "assets" / "two_link_arm.xml").write_text("<mujoco><shadowed/></mujoco>\n")
    return cwd


def _the_wheel_holds_one_top_level_package_with_its_data(wheel):
    with zipfile.ZipFile(wheel) as z:
        names = z.namelist()
        (info,) = {n.split("/")[0] for n in names if n.split("/")[0].endswith(".dist-info")}
        record = z.read(f"{info}/RECORD").decode()
        top_level = f"{info}/top_level.txt"
        if top_level in names:
            assert z.read(top_level).decode().split() == ["telerecon"]
    files = [n for n in names if not n.startswith(f"{info}/")]
    assert files and all(n.startswith("telerecon/") for n in files), files
    recorded = [line.split(",")[0] for line in record.splitlines() if line]
    assert {p.split("/")[0] for p in recorded} == {"telerecon", info}
    for sub in ("assets", "robot", "remote", "channel", "local", "scenarios"):
        assert f"telerecon/{sub}/__init__.py" in files
    xml = {n for n in files if n.startswith("telerecon/assets/") and n.endswith(".xml")}
    assert {"telerecon/assets/two_link_arm.xml", "telerecon/assets/arm3.xml",
            "telerecon/assets/arm7.xml"} <= xml
    assert xml == {f"telerecon/assets/{p.name}" for p in (REPO / "assets").glob("*.xml")}
    presets = {n for n in files if n.startswith("telerecon/scenarios/presets/")
               and n.endswith(".toml")}
    assert presets == {f"telerecon/scenarios/presets/{p.name}"
                       for p in (REPO / "scenarios" / "presets").glob("*.toml")}
    assert {f"telerecon/scenarios/presets/{p}.toml" for p in PRESETS} <= presets
    # the reference files a preset or a user's --set reference.file can name
    refs = {n for n in files if n.startswith("telerecon/scenarios/references/")}
    assert refs == {f"telerecon/scenarios/references/{p.name}"
                    for p in (REPO / "scenarios" / "references").glob("*.csv")}
    assert "telerecon/scenarios/references/wave.csv" in refs
    # license = "MIT" ships its text (PEP 639: the wheel's .dist-info/licenses/)
    assert f"{info}/licenses/LICENSE" in names
    with zipfile.ZipFile(wheel) as z:
        assert z.read(f"{info}/licenses/LICENSE") == (REPO / "LICENSE").read_bytes()
        meta = z.read(f"{info}/METADATA").decode()
    assert "License-Expression: MIT" in meta and "License-File: LICENSE" in meta


SCRIPT = """
import sys
from importlib.resources import files
from pathlib import Path

import telerecon as tr
from telerecon.assets import asset_path
from telerecon.config import list_presets

print(Path(tr.__file__).resolve())
names = [name for name, _ in list_presets()]
print(" ".join(names))
arm = asset_path("two_link_arm.xml")
assert arm.is_file() and "<shadowed/>" not in arm.read_text(), arm
assert arm.read_text() == files("telerecon.assets").joinpath("two_link_arm.xml").read_text()
print(arm.resolve())
wave = files("telerecon.scenarios").joinpath("references", "wave.csv")
assert wave.is_file() and "<shadowed/>" not in wave.read_text(), wave
r = tr.run("compare", {"sim.T": 2.0, "local.methods": ["proposed"]})
print(r[0].metrics["proposed"]["ise_q"])
print(sorted(m for m in sys.modules if m.split(".")[0] in ("assets", "robot", "local")))
"""


def _the_installed_wheel_runs_from_a_directory_that_shadows_its_folders(venv, shadowing_dir):
    out = _check([str(venv / "bin" / "python"), "-c", SCRIPT], cwd=shadowing_dir, env=_env())
    where, names, arm, ise, shadows = out.stdout.strip().splitlines()
    site = venv.resolve()
    assert Path(where).is_relative_to(site) and not Path(where).is_relative_to(REPO)
    assert Path(arm).is_relative_to(site)
    assert PRESETS <= set(names.split())
    assert 0 < float(ise) < 1
    assert shadows == "[]"  # the user's folders were never imported


def _python_dash_m_and_the_console_script(venv, shadowing_dir):
    for cmd in ([str(venv / "bin" / "python"), "-m", "telerecon", "list"],
                [str(venv / "bin" / "telerecon"), "list"]):
        out = _check(cmd, cwd=shadowing_dir, env=_env())
        assert PRESETS <= {line.split()[0] for line in out.stdout.splitlines()}, out.stdout
        assert out.stderr == ""
    script = (venv / "bin" / "telerecon").read_text()
    assert script.startswith(f"#!{venv / 'bin' / 'python'}")
    out = _check([str(venv / "bin" / "telerecon"), "run", "compare", "--set", "sim.T=2",
                  "--set", "local.methods=proposed", "--json", "--headless"],
                 cwd=shadowing_dir, env=_env())
    assert json.loads(out.stdout)["scenario"] == "compare"


def test_the_wheel_is_the_whole_program(wheel, venv, shadowing_dir):
    """The wheel built once and installed once (one process test): what it holds, then
    what it runs."""
    _the_wheel_holds_one_top_level_package_with_its_data(wheel)
    _the_installed_wheel_runs_from_a_directory_that_shadows_its_folders(venv, shadowing_dir)
    _python_dash_m_and_the_console_script(venv, shadowing_dir)
