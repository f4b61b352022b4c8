"""The optional compiled build (setup.py, SHIPATT_COMPILE=1; issue 17).

mypyc turns every annotation of a compiled module into a run-time check, so a module that no
longer type-checks would not build, and one that annotates what it does not really take would
raise where the interpreted build runs on (a numpy scalar where ``bool`` is promised, a proxy
where a class is named). The type check runs here on every build; CI's compiled tier
(.ci/compiled-tier) builds the modules and runs the output-pinning tests against them.
"""
from __future__ import annotations

import importlib
import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

import firmware_py
from firmware_py import COMPILED_MODULES

ROOT = Path(__file__).resolve().parents[1]


def test_the_listed_modules_exist_and_type_check(tmp_path):
    files = [ROOT / "firmware_py" / f"{m}.py" for m in COMPILED_MODULES]
    assert all(f.is_file() for f in files), [f.name for f in files if not f.is_file()]
    if importlib.util.find_spec("mypy") is None:
        if os.environ.get("SHIPATT_EXPECT_COMPILED") == "1":
            pytest.fail("the compiled tier needs mypy: pip install -e '.[compile]'")
        pytest.skip("mypy is in the compile extra: pip install -e '.[compile]' (CI's compiled tier runs this)")
    r = subprocess.run([sys.executable, "-m", "mypy", "--config-file", str(ROOT / "pyproject.toml"),
                        "--cache-dir", str(tmp_path / "mypy-cache"), *map(str, files)],
                       capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stdout + r.stderr


def test_the_build_says_what_it_is():
    kinds = {m: not importlib.import_module(f"firmware_py.{m}").__file__.endswith(".py")
             for m in COMPILED_MODULES}
    # all or nothing: a half-compiled tree would mix two builds' behaviour
    assert len(set(kinds.values())) == 1, kinds
    assert firmware_py.compiled() is kinds["loop"]
    if os.environ.get("SHIPATT_EXPECT_COMPILED") == "1":      # set by .ci/compiled-tier
        assert firmware_py.compiled(), "the compiled tier is running the interpreted modules"


def test_version_names_the_build():
    r = subprocess.run([sys.executable, "-m", "tools.cli", "--version"], capture_output=True, text=True,
                       cwd=ROOT)
    kind = "compiled" if firmware_py.compiled() else "interpreted"
    assert firmware_py.build_name() == kind
    assert r.returncode == 0 and r.stdout.strip().endswith(f"({kind} build)"), r.stdout + r.stderr
