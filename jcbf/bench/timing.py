"""How every benchmark measures: ahead-of-time compilation, warm-up, best-of-repeats wall
and CPU time, peak memory, the machine it ran on, and the checks of the sizes and repeats
that every bench takes.

A measurement compiles ``jax.jit(f).lower(...).compile()`` (timed apart, :func:`aot`),
calls the executable once to warm up, then keeps the best of `repeats` timed repeats, each
of one or more calls (:func:`time_compiled`), all with ``block_until_ready``.
"""

from __future__ import annotations

import math
import os
import platform
import sys
import time
from collections.abc import Callable, Iterable
from typing import Any

import jax

from jcbf.common.errors import InputError
from jcbf.common.validate import check_int, check_seed

# A timed repeat runs the solver this long at least (several calls for small batches),
# so that the per-call figure is not one timer tick.
MIN_REPEAT_S = 0.2


def aot(fn: Callable, args: tuple, compiler_options: dict | None = None,
        **static) -> tuple[Any, float]:
    """(executable, compile seconds) of ``jax.jit(fn)`` for `args`; keyword arguments are
    static; `compiler_options` are XLA debug options for this compile only (None: the
    process's, from XLA_FLAGS). Lowering and compiling are timed together; call the
    executable with `args`."""
    start = time.perf_counter()
    compiled = jax.jit(fn, static_argnames=tuple(static)).lower(*args, **static).compile(
        compiler_options=compiler_options)
    return compiled, time.perf_counter() - start


def time_compiled(compiled: Callable, args: tuple, repeats: int,
                  min_repeat_s: float = MIN_REPEAT_S) -> tuple[dict[str, float], Any]:
    """Warm-up call, then the best of `repeats` timed repeats (each at least min_repeat_s,
    several calls if one is shorter), all with block_until_ready. Returns (timing, the
    warm-up call's output)."""
    start = time.perf_counter()
    out = jax.block_until_ready(compiled(*args))
    first_s = time.perf_counter() - start
    calls = max(1, math.ceil(min_repeat_s / max(first_s, 1e-9)))
    best, best_cpu = math.inf, math.inf
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        for _ in range(calls):
            last = compiled(*args)
        jax.block_until_ready(last)
        best = min(best, (time.perf_counter() - start) / calls)
        best_cpu = min(best_cpu, (time.process_time() - start_cpu) / calls)
    return {"seconds_per_call": best, "cpu_seconds_per_call": best_cpu,
            "first_call_s": first_s}, out


def rss_peak_bytes() -> int | None:
    """This process's peak resident set size so far (ru_maxrss), in bytes."""
    try:
        import resource
    except ImportError:  # not on this platform
        return None
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return int(peak if sys.platform == "darwin" else peak * 1024)  # macOS: bytes; Linux: KiB


def machine_info() -> dict[str, Any]:
    """The machine a report was measured on: CPU, device, versions, load average."""
    device = jax.devices()[0]
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if "model name" in line)
    except (OSError, StopIteration):
        pass
    info = {
        "cpu_count": os.cpu_count(),
        "cpu": cpu,
        "jax_backend": jax.default_backend(),
        "device": device.device_kind,
        "jax_version": jax.__version__,
        "python": platform.python_version(),
    }
    if hasattr(os, "getloadavg"):
        # Timings on a shared machine are only as good as its idle share.
        info["load_average_1min_at_start"] = round(os.getloadavg()[0], 2)
    return info


def progress(message: str) -> None:
    """A progress line on stderr (stdout holds the report)."""
    print(message, file=sys.stderr, flush=True)


def check_sizes(field: str, values: Iterable, *, allow_empty: bool = False
                ) -> tuple[int, ...]:
    """Batch sizes or environment counts: integers >= 1, at least one unless allow_empty."""
    sizes = tuple(check_int(field, v, 1) for v in values)
    if not sizes and not allow_empty:
        raise InputError.for_field(field, "must list at least one size, got none")
    return sizes


def check_repeats_and_seed(repeats: int, seed: int) -> None:
    """`repeats` timed repeats (>= 1) of a measurement from seed `seed`."""
    check_int("repeats", repeats, 1)
    check_seed("seed", seed)
