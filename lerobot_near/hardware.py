"""What a CPU timing depends on, and the dtype that follows from it.

bf16 autocast (``--policy.use_amp=true``) pays off only where the CPU has native bf16 matmuls (AVX512-BF16
or AMX); elsewhere it emulates them and NEaR's training step runs many times slower than in fp32. So the
choice is read from the CPU's flags, never hard-coded: ``python -m lerobot_near.hardware`` prints the facts
and the ``--policy.use_amp`` value for this machine.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

FLAGS_OF_INTEREST = ("avx2", "fma", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile")


def machine_info(cpuinfo: Path = Path("/proc/cpuinfo")) -> dict:
    """The CPU model, its vector/bf16 flags and the core count."""
    model, flags = "unknown", set()
    if cpuinfo.exists():
        for line in cpuinfo.read_text().splitlines():
            key, _, value = line.partition(":")
            if key.strip() == "model name" and model == "unknown":
                model = value.strip()
            elif key.strip() == "flags" and not flags:
                flags = set(value.split())
    return {
        "cpu_model": model,
        "cpu_flags": [f for f in FLAGS_OF_INTEREST if f in flags],
        "cores": os.cpu_count(),
    }


def native_bf16(info: dict | None = None) -> bool:
    """Whether this CPU multiplies bf16 natively (then bf16 autocast is the faster dtype)."""
    info = machine_info() if info is None else info
    return bool({"avx512_bf16", "amx_bf16"} & set(info["cpu_flags"]))


if __name__ == "__main__":
    if sys.argv[1:] == ["--use_amp"]:
        print(str(native_bf16()).lower())
    else:
        print(json.dumps({**machine_info(), "use_amp": native_bf16()}))
