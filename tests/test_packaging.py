"""The wheel works on its own: built offline, installed into a fresh virtual environment, run elsewhere.

The source tree is copied to a temporary directory (so the checkout gets no build/ or egg-info), built
with ``python -m build --no-isolation`` (an sdist, then the wheel from that sdist, as a user installing
from an index would get), and the wheel is installed with ``pip --no-deps --no-index`` into a new venv.
The dependencies come from the environment running the tests: the new venv sees the system site-packages
and, through a ``.pth`` file of plain path lines, this environment's own site-packages. Plain lines do
not run that directory's ``.pth`` hooks, so an editable install of the checkout there stays out of the
new venv; the test checks the imported package is the installed one anyway. The commands then run from a
directory outside the checkout, with ``PYTHONPATH`` unset.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SOURCES = ("pyproject.toml", "README.md", "quad_offboard", "sitl", "config")

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not (ROOT / "pyproject.toml").is_file(), reason="needs the source checkout"),
]


def _run(cmd: list[str], *, cwd: Path, env: dict[str, str], check: bool = True) -> subprocess.CompletedProcess:
    done = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=900)
    if check and done.returncode != 0:
        pytest.fail(f"{' '.join(map(str, cmd))} exited {done.returncode}\n--- stdout\n{done.stdout}\n"
                    f"--- stderr\n{done.stderr}")
    return done


def _clean_env(**extra: str) -> dict[str, str]:
    # NUMBA_CACHE_DIR too: quad_offboard.jit sets it in this process when first imported, and the new
    # venv's kernels go to its own cache (XDG_CACHE_HOME below)
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV", "NUMBA_CACHE_DIR")}
    env.update(extra)
    return env


def _copy_sources(dest: Path) -> Path:
    dest.mkdir()
    for name in SOURCES:
        if (ROOT / name).is_dir():
            shutil.copytree(ROOT / name, dest / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        else:
            shutil.copy2(ROOT / name, dest / name)
    return dest


def _make_venv(venv: Path, cwd: Path) -> tuple[Path, Path]:
    """A fresh venv that borrows this environment's packages (pip, setuptools, numpy, ...): its python
    and its site-packages. No pip of its own (ensurepip would add an older setuptools ahead of ours)."""
    env = _clean_env()
    _run([sys.executable, "-m", "venv", "--system-site-packages", "--without-pip", str(venv)], cwd=cwd, env=env)
    python = venv / "bin" / "python"
    site = Path(_run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                     cwd=cwd, env=env).stdout.strip())
    deps = dict.fromkeys(sysconfig.get_paths()[k] for k in ("purelib", "platlib"))
    (site / "_test_dependencies.pth").write_text("".join(f"{d}\n" for d in deps))
    return python, site


def _pip_install(python: Path, *args: str, cwd: Path) -> None:
    _run([str(python), "-m", "pip", "install", "--no-deps", "--no-index", "--disable-pip-version-check", *args],
         cwd=cwd, env=_clean_env())


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> dict[str, Path]:
    """Build the wheel offline and install it into a fresh venv; the paths of what was made."""
    pytest.importorskip("build", reason="the test extra (pip install -e '.[test]') provides build")
    tmp = tmp_path_factory.mktemp("packaging")
    src, dist, run = _copy_sources(tmp / "src"), tmp / "dist", tmp / "run"
    _run([sys.executable, "-m", "build", "--no-isolation", "--outdir", str(dist), str(src)], cwd=tmp,
         env=_clean_env())
    wheels = sorted(dist.glob("quad_offboard-*.whl"))
    assert len(wheels) == 1, f"expected one wheel in {dist}: {sorted(p.name for p in dist.iterdir())}"
    venv = tmp / "venv"
    python, site = _make_venv(venv, tmp)
    _pip_install(python, "--ignore-installed", str(wheels[0]), cwd=tmp)
    run.mkdir()
    return {"wheel": wheels[0], "venv": venv, "site": site, "run": run, "tmp": tmp}


def _venv_env(installed: dict[str, Path]) -> dict[str, str]:
    bin_dir = installed["venv"] / "bin"
    # numba's cache away from the user's: the installed kernels have their own paths anyway
    return _clean_env(PATH=f"{bin_dir}{os.pathsep}{os.environ.get('PATH', '')}", VIRTUAL_ENV=str(installed["venv"]),
                      XDG_CACHE_HOME=str(installed["tmp"] / "cache"))


def _imported_files(python: Path, cwd: Path, env: dict[str, str]) -> list[str]:
    code = ("import json, quad_offboard, sitl, quad_offboard.config as c; "
            "print(json.dumps([quad_offboard.__file__, sitl.__file__, str(c.bundled_root())]))")
    return json.loads(_run([str(python), "-c", code], cwd=cwd, env=env).stdout)


def test_the_wheel_holds_every_module_and_every_bundled_file(installed):
    names = set(zipfile.ZipFile(installed["wheel"]).namelist())
    for top in ("quad_offboard", "sitl"):
        for p in (ROOT / top).rglob("*.py"):
            if "__pycache__" not in p.parts:
                assert p.relative_to(ROOT).as_posix() in names
    bundled = sorted(p.relative_to(ROOT / "config").as_posix() for p in (ROOT / "config").rglob("*.yaml"))
    assert bundled
    for rel in bundled:  # any subdirectory of config/, including ones added later
        assert f"quad_offboard/bundled/{rel}" in names


def test_the_installed_package_is_the_one_imported(installed):
    files = _imported_files(installed["venv"] / "bin" / "python", installed["run"], _venv_env(installed))
    site = installed["site"].resolve()
    for f in files:
        assert Path(f).resolve().is_relative_to(site), f"{f} is not from the new venv ({site})"
    assert Path(files[2]).name == "bundled"


def test_simulate_circle_from_elsewhere_matches_the_checkout(installed):
    """The installed ``simulate`` on the plain path (``QUAD_OFFBOARD_NO_JIT=1``, the documented switch)
    against the checkout's compiled one: the installed package runs without numba's kernels and gives
    the same figures. Compiling the batch kernels cold in the new venv would cost half a minute and
    check nothing the demo below does not: that flight runs the installed compiled path."""
    env, run = _venv_env(installed), installed["run"]
    out = _run([str(installed["venv"] / "bin" / "quad-offboard"), "simulate", "circle", "--json", "installed.json"],
               cwd=run, env={**env, "QUAD_OFFBOARD_NO_JIT": "1"})
    assert "simulate circle" in out.stdout and "max_error_m" in out.stdout
    assert "compiled path unavailable (disabled by QUAD_OFFBOARD_NO_JIT=1)" in out.stderr
    got = json.loads((run / "installed.json").read_text())
    assert got["scenario"] == "circle" and got["diverged"] is False
    # the same run from the checkout: the bundled files are the checkout's, so the figures agree
    ref_file = installed["tmp"] / "checkout.json"
    _run([sys.executable, "-m", "quad_offboard", "simulate", "circle", "--json", str(ref_file)], cwd=ROOT,
         env=dict(os.environ))
    ref = json.loads(ref_file.read_text())
    assert got.keys() == ref.keys()
    for key, value in ref.items():
        if isinstance(value, float):
            assert got[key] == pytest.approx(value, rel=1e-9, abs=1e-12), key
        else:
            assert got[key] == value, key


def test_design_and_an_unknown_name_from_elsewhere(installed):
    env, run = _venv_env(installed), installed["run"]
    exe = str(installed["venv"] / "bin" / "quad-offboard")
    out = _run([exe, "design"], cwd=run, env=env).stdout
    assert re.search(r"K_p = lim xi\(s\) G\(s\)", out) and "det K_p" in out
    bad = _run([exe, "simulate", "circel"], cwd=run, env=env, check=False)
    assert bad.returncode == 2
    assert "no scenario named 'circel'; known: " in bad.stderr and "'circle'" in bad.stderr


def test_sitl_help_from_elsewhere(installed):
    env, run = _venv_env(installed), installed["run"]
    out = _run([str(installed["venv"] / "bin" / "quad-sitl"), "--help"], cwd=run, env=env).stdout
    assert out.startswith("usage: quad-sitl") and "--flavour" in out and "``" not in out
    top = _run([str(installed["venv"] / "bin" / "quad-offboard"), "--help"], cwd=run, env=env).stdout
    assert top.startswith("usage: quad-offboard") and "simulate" in top and "``" not in top


def test_the_readme_demo_from_elsewhere(installed):
    """The installed app starts the installed SITL as a child and flies the circle over MAVLink on
    127.0.0.1 (lockstep, so the figures do not depend on the machine's load), on the compiled path:
    numba compiles the installed package's kernels into the new venv's own cache."""
    env, run = _venv_env(installed), installed["run"]
    assert "QUAD_OFFBOARD_NO_JIT" not in env
    _run([str(installed["venv"] / "bin" / "quad-offboard"), "demo", "--lockstep", "--headless", "--log",
          str(run / "demo-log"), "--json", "demo.json"], cwd=run, env=env)
    # numba keeps each source directory's kernels in <name>_<sha1 of its absolute path> (its
    # user-provided cache locator): the controller step compiled from the installed files, not the checkout's
    control = os.path.join(str(installed["site"]), "quad_offboard", "control")
    digest_dirs = list((installed["tmp"] / "cache" / "quad-offboard" / "numba").iterdir())
    assert len(digest_dirs) == 1, digest_dirs
    kernels = digest_dirs[0] / f"control_{hashlib.sha1(control.encode()).hexdigest()}"
    assert sorted(kernels.glob("fast_step.*.nbi")), sorted(p.name for p in digest_dirs[0].iterdir())
    doc = json.loads((run / "demo.json").read_text())
    assert doc["completed"] is True and doc["exit_code"] == 0 and doc["failsafe"] is None
    assert doc["scenario"] == "circle" and doc["diverged"] is False and doc["ticks"] > 0
    assert (run / "demo-log" / "controller_log.csv").is_file()


def test_an_editable_install_reads_the_source_tree(tmp_path):
    """``pip install -e .`` (the README's and CI's install): the bundled names are the tree's config/ as
    edited, with no reinstall."""
    src, run = _copy_sources(tmp_path / "src"), tmp_path / "run"
    run.mkdir()
    python, _ = _make_venv(tmp_path / "venv", tmp_path)
    _pip_install(python, "--no-build-isolation", "-e", str(src), cwd=tmp_path)
    env = _clean_env(PATH=f"{python.parent}{os.pathsep}{os.environ.get('PATH', '')}",
                     VIRTUAL_ENV=str(tmp_path / "venv"), XDG_CACHE_HOME=str(tmp_path / "cache"))
    files = _imported_files(python, run, env)
    assert Path(files[0]).resolve() == (src / "quad_offboard" / "__init__.py").resolve()
    assert Path(files[2]).resolve() == (src / "config").resolve()
    shutil.copy2(src / "config" / "scenarios" / "hover.yaml", src / "config" / "scenarios" / "my-hover.yaml")
    bad = _run([str(python.parent / "quad-offboard"), "simulate", "circel"], cwd=run, env=env, check=False)
    assert bad.returncode == 2 and "'circle'" in bad.stderr and "my-hover" in bad.stderr
    out = _run([str(python.parent / "quad-offboard"), "design"], cwd=run, env=env).stdout
    assert "det K_p" in out
