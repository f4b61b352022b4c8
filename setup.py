"""Optional compiled build (issue 17; BENCHMARKS.md, "Compiled build").

``pip install .`` installs pure Python, the default. ``SHIPATT_COMPILE=1`` compiles the firmware
modules of :data:`firmware_py.COMPILED_MODULES` with mypyc (mypy and a C compiler at build time,
nothing more at run time)::

    pip install '.[compile]' && SHIPATT_COMPILE=1 pip install --no-build-isolation --force-reinstall --no-deps .
    SHIPATT_COMPILE=1 python setup.py build_ext --inplace      # in a source tree (bench, CI)

The outputs are byte-identical (CI's compiled tier, .ci/compiled-tier, replays the golden logs
against it). Every annotation becomes a run-time check there, so these modules must type-check
(``[tool.mypy]`` in pyproject.toml; tests/test_compiled_build.py) and say what they really take.
"""
import os
import sys

from setuptools import setup


def _extensions():
    if os.environ.get("SHIPATT_COMPILE", "") != "1":
        return []
    from mypyc.build import mypycify

    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from firmware_py import COMPILED_MODULES

    return mypycify([os.path.join("firmware_py", f"{m}.py") for m in COMPILED_MODULES], opt_level="3")


setup(ext_modules=_extensions())
