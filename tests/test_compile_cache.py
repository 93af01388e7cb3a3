"""The compile cache is per user and private: a library another user could have planted is never loaded."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import casadi as ca
import pytest

from kernel import compile_cache
from kernel.ops import _compile, generated_c

pytestmark = pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None, reason="no C compiler")
OTHER_USER = 65534  # nobody
as_root = pytest.mark.skipif(os.geteuid() != 0, reason="giving a file to another user needs root")


def double() -> ca.Function:
    x = ca.SX.sym("x")
    return ca.Function("cache_test_double", [x], [2.0 * x])


def plant_library(path, marker):
    """A shared library that, when loaded, leaves ``marker`` behind (its constructor runs at load)."""
    source = path.with_suffix(".planted.c")
    source.write_text('#include <stdio.h>\n__attribute__((constructor)) static void planted(void) {\n'
                      f'    FILE *f = fopen("{marker}", "w"); if (f) fclose(f);\n}}\n')
    compiler = shutil.which("cc") or shutil.which("gcc")
    subprocess.run([compiler, "-shared", "-fPIC", str(source), "-o", str(path)], check=True)
    source.unlink()


@pytest.fixture
def cache(tmp_path, monkeypatch):
    folder = tmp_path / "cache"
    monkeypatch.setenv("BIO2HAPTIC_CACHE", str(folder))
    compile_cache.cache_folder()
    return folder


def expected_library(cache):
    stem, _ = generated_c(double())
    return cache / f"{stem}.so"


def test_the_default_cache_is_per_user_and_private(tmp_path, monkeypatch):
    monkeypatch.delenv("BIO2HAPTIC_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    old = os.umask(0)  # a permissive umask must not make the cache shared
    try:
        folder = compile_cache.cache_folder()
    finally:
        os.umask(old)
    assert folder == tmp_path / "xdg" / "bio2haptic" / "c"
    assert folder.stat().st_mode & 0o777 == 0o700
    assert folder.stat().st_uid == os.geteuid()


def test_a_trusted_library_is_loaded_from_the_cache(cache, tmp_path):
    """The control for the tests below: a planted library that passes the checks does get loaded."""
    marker = tmp_path / "loaded"
    plant_library(expected_library(cache), marker)
    os.chmod(expected_library(cache), 0o700)
    with pytest.raises(RuntimeError):  # the planted library has no such function; loading ran its constructor
        _compile(double())
    assert marker.exists()


@as_root
def test_a_library_owned_by_another_user_is_not_loaded_but_rebuilt(cache, tmp_path):
    marker, library = tmp_path / "loaded", expected_library(cache)
    plant_library(library, marker)
    os.chown(library, OTHER_USER, OTHER_USER)
    os.chmod(library, 0o755)
    compiled = _compile(double())
    assert float(compiled(3.0)) == pytest.approx(6.0, abs=1e-12)
    assert not marker.exists()
    assert library.stat().st_uid == os.geteuid()  # replaced by our own build
    assert sorted(path.name for path in cache.iterdir()) == [library.name]  # no sources or partial builds left


def test_a_group_writable_library_is_not_loaded_but_rebuilt(cache, tmp_path):
    marker, library = tmp_path / "loaded", expected_library(cache)
    plant_library(library, marker)
    os.chmod(library, 0o777)
    assert float(_compile(double())(3.0)) == pytest.approx(6.0, abs=1e-12)
    assert not marker.exists()
    assert library.stat().st_mode & 0o022 == 0


def test_a_symbolic_link_is_not_followed(cache, tmp_path):
    marker, elsewhere = tmp_path / "loaded", tmp_path / "elsewhere.so"
    plant_library(elsewhere, marker)
    os.chmod(elsewhere, 0o700)
    expected_library(cache).symlink_to(elsewhere)
    assert float(_compile(double())(3.0)) == pytest.approx(6.0, abs=1e-12)
    assert not marker.exists()


@pytest.mark.parametrize("mode", [0o777, 0o770, 0o702])
def test_a_cache_others_can_write_is_refused(cache, tmp_path, mode):
    marker = tmp_path / "loaded"
    plant_library(expected_library(cache), marker)
    os.chmod(expected_library(cache), 0o700)
    os.chmod(cache, mode)
    with pytest.raises(compile_cache.UnsafeCacheError, match=f"writable by group or others \\(mode 0{mode:o}\\)"):
        _compile(double())
    assert not marker.exists()


@as_root
def test_a_cache_owned_by_another_user_is_refused(cache, tmp_path):
    marker = tmp_path / "loaded"
    plant_library(expected_library(cache), marker)
    os.chmod(expected_library(cache), 0o700)
    os.chown(cache, OTHER_USER, OTHER_USER)
    with pytest.raises(compile_cache.UnsafeCacheError, match=f"owned by uid {OTHER_USER}"):
        _compile(double())
    assert not marker.exists()


def test_the_refusal_is_one_line_with_exit_code_2(tmp_path):
    cache = tmp_path / "shared"
    cache.mkdir()
    os.chmod(cache, 0o777)
    env = {**os.environ, "BIO2HAPTIC_CACHE": str(cache), "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    done = subprocess.run([sys.executable, "-m", "bio2haptic", "render", "needle_fast", "--out",
                           str(tmp_path / "out")], capture_output=True, text=True, env=env, cwd=tmp_path)
    assert done.returncode == 2
    errors = [line for line in done.stderr.splitlines() if not line.startswith("[")]
    assert errors == [f"bio2haptic render: error: compile cache {cache} is writable by group or others (mode 0777), "
                      f"so compiled code is not loaded from it; run 'chmod 700 {cache}' as its owner, or set "
                      "BIO2HAPTIC_CACHE to a private folder"]
    assert not (tmp_path / "out").exists()
