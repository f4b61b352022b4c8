"""shipatt stern-unit firmware logic: pure, no I/O, time comes in as data."""

# The modules the optional compiled build compiles with mypyc (setup.py, SHIPATT_COMPILE=1):
# the per-frame and per-sample logic, scalar Python, where compiling pays. The filter's numpy
# modules and the codec's generated packers stay interpreted (BENCHMARKS.md, "Compiled build").
COMPILED_MODULES = (
    "alignment", "codec", "e2e", "earth", "imu_gate", "inbound", "inbound_columns", "integrity", "judgement", "loop",
    "loop_stats", "master_age", "measurements", "modes", "output_schedule", "quat", "reanchor", "sensor_errors",
    "ship_time", "status_flags", "stern_history", "strapdown", "thermal",
)


def compiled() -> bool:
    """Is this the compiled build? Benchmarks and ``shipatt --version`` say which build they ran;
    the outputs are the same (tests/test_golden_replay.py in CI's compiled tier)."""
    from importlib.util import find_spec

    spec = find_spec(f"{__name__}.loop")    # one of COMPILED_MODULES; found, not imported
    return spec is not None and spec.origin is not None and not spec.origin.endswith(".py")


def build_name() -> str:
    """``"compiled"`` or ``"interpreted"``: the build as ``shipatt --version`` and the benchmarks
    name it."""
    return "compiled" if compiled() else "interpreted"
