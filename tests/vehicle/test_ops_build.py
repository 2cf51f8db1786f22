"""Where compiled code goes and what compiles it: the cache folder's environment variables in order,
the compiler from $CC or the fallbacks, and a shared library built, loaded and called."""
import ctypes
import shutil

import pytest

from vehicle.ops import build_shared, c_compiler, cache_dir


def test_the_cache_folder_follows_the_environment(tmp_path, monkeypatch):
    monkeypatch.delenv("LATSTAB_CACHE_DIR", raising=False)
    monkeypatch.delenv("XDG_CACHE_HOME", raising=False)
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert cache_dir() == tmp_path / "home" / ".cache" / "latstab"
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_dir() == tmp_path / "xdg" / "latstab"
    monkeypatch.setenv("LATSTAB_CACHE_DIR", str(tmp_path / "mine"))
    assert cache_dir() == tmp_path / "mine"


@pytest.mark.skipif(shutil.which("gcc") is None, reason="no gcc")
def test_the_compiler_is_cc_when_it_exists_else_a_fallback(tmp_path, monkeypatch):
    monkeypatch.setenv("CC", "gcc")
    assert c_compiler() == shutil.which("gcc")
    monkeypatch.setenv("CC", str(tmp_path / "no-such-compiler"))
    assert c_compiler() is not None and c_compiler() != str(tmp_path / "no-such-compiler")


@pytest.mark.skipif(c_compiler() is None, reason="no C compiler")
def test_a_built_library_is_in_place_and_answers(tmp_path):
    src = tmp_path / "twice.c"
    src.write_text("double twice(double x) { return 2.0 * x; }\n")
    target = tmp_path / "lib" / "twice.so"
    build_shared(src, target)
    assert target.exists() and [p.name for p in target.parent.iterdir()] == ["twice.so"]   # no temporary left
    lib = ctypes.CDLL(str(target))
    lib.twice.restype, lib.twice.argtypes = ctypes.c_double, [ctypes.c_double]
    assert lib.twice(1.25) == 2.5
    bad = tmp_path / "bad.c"
    bad.write_text("this is not C\n")
    with pytest.raises(RuntimeError, match="compiling .*bad.c failed"):
        build_shared(bad, tmp_path / "lib" / "bad.so")
    assert [p.name for p in target.parent.iterdir()] == ["twice.so"]
