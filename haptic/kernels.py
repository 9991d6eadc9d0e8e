"""The compiled forms of ``controllers``' kernels (numba, ``fastmath=False``, ``cache=True``).

``controllers.law_kernel.law_step`` is the one definition of the per-axis force law (PD,
compensator, motor command); this module compiles it unchanged, so the single tick
(``haptic.force_law.ForceLaw``), the batch (``haptic.batch.BatchLoop``) and the bench run the
same maths, and ``tests/test_law_kernel.py`` checks compiled against interpreted bit for bit.

``error_model="numpy"``: a division by zero would give inf/NaN, as numpy does, instead of a
Python exception checked at every division; the kernel's divisors are periods, masses and layer
widths that its parameters' validation keeps positive (so the interpreted form never raises
either), and a diverging batch environment only produces NaN, which the batch reports.

No fastmath: reassociation or fused multiply-adds would change the last bits, which the sliding
loop amplifies (``controllers.law_kernel``'s docstring). ``cache=True``: the machine code is
kept beside ``controllers/law_kernel.py`` (``__pycache__``, or numba's user cache where that is
read-only) and reloaded by the next process; the first call of a process compiles or loads it,
which :func:`warm_up` does on a tiny input and times, so that no measurement hides it
(``haptic bench`` prints it on its own line).
"""

from __future__ import annotations

import time
import types

import numba
import numpy as np

from controllers import law_kernel as _lk
from controllers import net_kernel as _nk

__all__ = ["jit", "first_call", "first_calls", "law_step", "law_step_one", "law_net_step", "net_step", "warm_up",
           "warm_up_s"]

_jit = numba.njit(cache=True, fastmath=False, nogil=True, error_model="numpy")
jit = _jit
"""The project's compile settings (no fastmath, cached, nogil, numpy's error model): a block whose
one definition lives elsewhere in ``haptic`` compiles itself with this (``haptic.scaling.limit_rows``)."""
law_step = _jit(_lk.law_step)
"""``controllers.law_kernel.law_step`` compiled (same arguments)."""
# law_step_one calls ``law_step`` by its global name: compiled with that name bound to the
# compiled step (same code object, so numba caches it beside controllers/law_kernel.py and a change
# there invalidates both; a closure instead was re-keyed by numba in every process and missed).
law_step_one = _jit(types.FunctionType(_lk.law_step_one.__code__, {**vars(_lk), "law_step": law_step},
                                       "law_step_one", _lk.law_step_one.__defaults__))
"""``controllers.law_kernel.law_step_one`` around the compiled step (one axis, floats in, tuple out)."""
net_step = _jit(_nk.net_step)
"""``controllers.net_kernel.net_step`` compiled (one axis' safety net)."""
_align = _jit(_lk.align)
law_net_step = _jit(types.FunctionType(_lk.law_net_step.__code__,
                                       {**vars(_lk), "law_step": law_step, "net_step": net_step, "align": _align},
                                       "law_net_step"))
"""``controllers.law_kernel.law_net_step`` around the compiled step, net and re-alignment (the same
code-object trick as ``law_step_one``)."""

#: Seconds the first :func:`warm_up` of this process took (compile, or load from the cache); None
#: before it ran.
warm_up_s: float | None = None

#: Every compiled block's first call in this process: name -> (seconds, loaded from numba's cache).
#: Filled by :func:`first_call` (the blocks' modules call it at import, ``BatchLoop`` when built);
#: ``haptic bench`` prints the sum on its own line, so that no figure carries a compile.
first_calls: dict[str, tuple[float, bool]] = {}


def first_call(name: str, fn, *args, dispatcher=None) -> None:
    """Call ``fn`` once on ``args`` (a tiny input), compiling the numba ``dispatcher`` it runs
    (default: ``fn`` itself) or loading it from numba's cache, and note the time and which of the two
    in :data:`first_calls` (once per name)."""
    t0 = time.perf_counter()
    fn(*args)
    if name not in first_calls:
        first_calls[name] = (time.perf_counter() - t0, bool((dispatcher or fn).stats.cache_hits))


def warm_up() -> float:
    """Compile (or load from numba's cache) :data:`law_step` on a one-axis input; returns the
    seconds it took (microseconds once this process has it). ``ForceLaw`` and ``BatchLoop`` run it
    when they are built, so the compile lands there, not in the first tick of a measurement; the
    first call's time is kept in :data:`warm_up_s`."""
    global warm_up_s
    from controllers.pd import PDParams
    from controllers.reference_model import ReferenceModelParams
    from controllers.sliding_mode import CompensatorParams

    t0 = time.perf_counter()
    coef = _lk.coefficients(PDParams(kp=1.0), CompensatorParams(), ReferenceModelParams(), 4e-4, _lk.MODE_PD_SM)[None]
    args = (coef, _lk.rest_state(coef), np.zeros(1, dtype=np.int64), np.zeros((_lk.N_IN, 1)), _lk.MODE_PD_SM,
            np.zeros((_lk.N_OUT, 1)))
    law_step(*args)
    law_step_one(*args, 0, 0.0, 0.0, 0.0, 0.0)
    from controllers.passivity import NetParams

    ncoef = _nk.net_coefficients(NetParams(), 4e-4, 60.0, (0.1, 1.0, 1.0))[None]
    law_net_step(*args, ncoef, _nk.net_rest_state(ncoef))
    dt = time.perf_counter() - t0
    if warm_up_s is None:
        warm_up_s = dt
        first_calls.setdefault("law_step, law_step_one, law_net_step", (dt, bool(law_step.stats.cache_hits)))
    return dt
