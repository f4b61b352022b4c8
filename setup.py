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

    exts = mypycify([os.path.join("firmware_py", f"{m}.py") for m in COMPILED_MODULES], opt_level="3")
    for ext in exts:
        # IEEE arithmetic exactly as the interpreter does it: no fused multiply-add (gcc fuses by
        # default where the CPU has it, e.g. on the ARM of a ship's computer), so the compiled
        # build's outputs stay byte-identical to the interpreted ones on every platform
        ext.extra_compile_args = list(ext.extra_compile_args or []) + ["-ffp-contract=off"]
    return exts


setup(ext_modules=_extensions())
