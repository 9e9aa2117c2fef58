"""Running the exported policy where it will run: the host build and the Cortex-M4F build under QEMU (and the
int8 export's FPU-free Cortex-M3 build).

Both read raw little-endian input vectors and write raw outputs (firmware/core/nc_vectors.c); float
exports take float32 observations, int8 exports Q16 int32 observations.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

QEMU_CMD = ("qemu-system-arm", "-nographic", "-semihosting-config", "enable=on,target=native", "-icount", "shift=0")
# The firmware's image folder -> QEMU's board and core (the mps2-an385 is the an386's memory map with a Cortex-M3).
QEMU_BOARDS = {"m4f": ("mps2-an386", "cortex-m4"), "m3": ("mps2-an385", "cortex-m3")}
MPS2_SYSTICK_HZ = 25_000_000  # SysTick on the processor clock of QEMU's mps2 boards


@dataclass(frozen=True)
class TargetRun:
    outputs: np.ndarray
    stdout: str
    selftest_ok: bool
    instructions_per_inference: float | None  # QEMU -icount estimate (not cycles)


def _io_dtype(variant: str) -> type:
    return np.int32 if variant == "int8" else np.float32


def run_host(binary: Path, variant: str, inputs: np.ndarray) -> np.ndarray:
    with tempfile.TemporaryDirectory() as tmp:
        src, dst = Path(tmp) / "in.bin", Path(tmp) / "out.bin"
        np.ascontiguousarray(inputs, _io_dtype(variant)).tofile(src)
        subprocess.run([str(binary), "vectors", str(src), str(dst)], check=True, capture_output=True, timeout=600)
        return np.fromfile(dst, _io_dtype(variant)).reshape(-1, 4)


def run_qemu(elf: Path, variant: str, inputs: np.ndarray, timeout_s: float = 900.0, core: str = "m4f") -> TargetRun:
    """Boot the firmware under QEMU (self-test, timing, then every input through semihosting files) on the board
    of `core` (QEMU_BOARDS)."""
    if shutil.which(QEMU_CMD[0]) is None:
        raise FileNotFoundError("qemu-system-arm is not installed (scripts/bootstrap.sh installs it)")
    with tempfile.TemporaryDirectory() as tmp:
        np.ascontiguousarray(inputs, _io_dtype(variant)).tofile(Path(tmp) / "nc_vectors_in.bin")
        board, cpu = QEMU_BOARDS[core]
        command = [QEMU_CMD[0], "-M", board, "-cpu", cpu, *QEMU_CMD[1:], "-kernel", str(elf.resolve())]
        proc = subprocess.run(command, cwd=tmp, capture_output=True, text=True, timeout=timeout_s)
        out_path = Path(tmp) / "nc_vectors_out.bin"
        outputs = np.fromfile(out_path, _io_dtype(variant)).reshape(-1, 4) if out_path.exists() else np.empty((0, 4))
    ticks = re.search(r"ticks calibration_4000_instructions (\d+) inferences_(\d+) (\d+)", proc.stdout)
    per_inference = None
    if ticks and int(ticks.group(1)) > 0:  # instructions per SysTick tick, from the 4000-instruction loop
        per_inference = int(ticks.group(3)) * 4000.0 / int(ticks.group(1)) / int(ticks.group(2))
    if proc.returncode not in (0, 1):
        raise RuntimeError(f"QEMU run of {elf} failed ({proc.returncode}): {proc.stdout}{proc.stderr}")
    return TargetRun(outputs, proc.stdout, "selftest ok" in proc.stdout, per_inference)
