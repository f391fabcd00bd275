"""FLOPs and matmul rates, for ``benchmarks/speed.py``'s fraction-of-peak figures and its profile: a
function's FLOPs counted op by op, one matmul's achieved GFLOP/s timed alone, and the rate of each matmul
shape a profiled step ran."""

from __future__ import annotations

import time

import numpy as np
import torch


def count_flops(fn) -> float:
    """FLOPs of running ``fn()``: every op dispatched, counted with torch's FLOP formulas (matmuls and
    convolutions, which dominate). FlopCounterMode itself cannot be used: its module hooks break
    ``autograd.grad`` inside NEaR's step."""
    from torch.utils._python_dispatch import TorchDispatchMode
    from torch.utils.flop_counter import flop_registry

    class Counter(TorchDispatchMode):
        total = 0

        def __torch_dispatch__(self, func, types, args=(), kwargs=None):
            out = func(*args, **(kwargs or {}))
            if func._overloadpacket in flop_registry:
                self.total += flop_registry[func._overloadpacket](*args, **(kwargs or {}), out_val=out)
            return out

    # eager under the counter: compiling the gradient inside a dispatch mode left it running eager for the
    # rest of the process (a later --profile then timed ~350 eager ops a step instead of the compiled graphs)
    with torch.compiler.set_stance("force_eager"), Counter() as counter:
        fn()
    return float(counter.total)


def matmul_gflops(a_shape: tuple, b_shape: tuple, dtype: torch.dtype, device: str, reps: int = 10) -> float:
    """Achieved GFLOP/s of one matmul of these shapes, timed alone on this core (per torch thread count)."""
    a, b = (
        torch.randn(*a_shape, device=device, dtype=dtype),
        torch.randn(*b_shape, device=device, dtype=dtype),
    )
    a @ b
    if device == "cuda":
        torch.cuda.synchronize()
    t = time.perf_counter()
    for _ in range(reps):
        a @ b
    if device == "cuda":
        torch.cuda.synchronize()
    flop = 2 * a_shape[-2] * a_shape[-1] * b_shape[-1] * int(np.prod(a_shape[:-2] or [1]))
    return flop * reps / (time.perf_counter() - t) / 1e9


def matmul_peak_gflops(device: str, dtype: torch.dtype, n: int = 1024, reps: int = 10) -> float:
    """A large square matmul: the practical peak of this core."""
    return matmul_gflops((n, n), (n, n), dtype, device, reps)


def matmul_shape_rates(prof, total: float, dtype: torch.dtype, device: str) -> list[dict]:
    """Every matmul shape of a torch.profiler run (``total``: its self CPU time over all ops): its share of
    the time, and its GFLOP/s in the run against the same matmul timed alone; the largest share first."""
    shapes = []
    for e in prof.key_averages(group_by_input_shape=True):
        if e.key not in ("aten::mm", "aten::bmm", "aten::addmm") or not e.input_shapes:
            continue
        dims = [tuple(d) for d in e.input_shapes if d]
        if e.key == "aten::addmm":
            dims = dims[1:3]
        if len(dims) < 2 or len(dims[0]) != len(dims[1]):
            continue
        (*batch_dims, m, k), n = dims[0], dims[1][-1]
        flop = 2 * m * k * n * int(np.prod(batch_dims or [1]))
        in_step = flop * e.count / (e.self_cpu_time_total / 1e6) / 1e9
        alone = matmul_gflops(dims[0], (*batch_dims, k, n), dtype, device, reps=50)
        shapes.append(
            {
                "op": e.key,
                "shape": f"{'x'.join(map(str, [*batch_dims, m]))} @ {k}x{n}",
                "share": e.self_cpu_time_total / total,
                "gflops_in_step": in_step,
                "gflops_alone": alone,
            }
        )
    shapes.sort(key=lambda r: -r["share"])
    return shapes
