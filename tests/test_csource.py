"""The C99 export: compiled with the system's C compiler, fed a reference, checked against the streaming compensator."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from mbwpipe.compensate import CompensateOptions, Streaming
from mbwpipe.formats.csource import write_c
from mbwpipe.references import fast, lissajous

from .conftest import rect_rig
from .test_streaming import EFFECTS, MODE_FIRST

CC = shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")
pytestmark = pytest.mark.skipif(CC is None, reason="no C compiler (cc, gcc or clang) on this machine")

# a driver as a real-time target would run it: one mbw_step per sample, nothing else
DRIVER = r"""
#include <stdio.h>
#include <stdlib.h>
#include "mbw_compensator.h"
int main(int argc, char **argv) {
    FILE *f = fopen(argv[1], "rb"), *g = fopen(argv[2], "wb");
    static mbw_compensator c;
    double r[MBW_N_OUTPUTS], u[MBW_N_INPUTS];
    (void)argc;
    if (!f || !g) return 1;
    mbw_init(&c);
    while (fread(r, sizeof(double), MBW_N_OUTPUTS, f) == MBW_N_OUTPUTS) {
        mbw_step(&c, r, u);
        fwrite(u, sizeof(double), MBW_N_INPUTS, g);
    }
    fclose(f);
    fclose(g);
    printf("%lld %lld %lld %lld %lld\n", c.stats[0], c.stats[1], c.stats[2], c.stats[3], c.stats[4]);
    return 0;
}
"""


def run_c(tmp: Path, comp: Streaming, R: np.ndarray) -> tuple[np.ndarray, list[int]]:
    """Export ``comp``, compile it strictly (C99, every warning an error), feed ``R``; the commands and counts."""
    p = comp.params
    write_c(comp.layout, tmp, inputs=p.inputs, outputs=p.outputs, provenance={"test": "csource"})
    (tmp / "main.c").write_text(DRIVER)
    exe = tmp / "drive"
    subprocess.run([CC, "-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror", "-O2", "-o", str(exe),
                    str(tmp / "main.c"), str(tmp / "mbw_compensator.c"), "-lm"], check=True, capture_output=True)
    np.ascontiguousarray(R, dtype="<f8").tofile(tmp / "ref.bin")
    out = subprocess.run([str(exe), str(tmp / "ref.bin"), str(tmp / "u.bin")], check=True, capture_output=True,
                         text=True)
    return np.fromfile(tmp / "u.bin", dtype="<f8").reshape(-1, p.n_inputs), [int(v) for v in out.stdout.split()]


def test_c_export_equals_the_streaming_compensator_with_every_effect(tmp_path, ideal_rig):
    p = ideal_rig.params
    comp = Streaming(p, EFFECTS, sample_rate_hz=1e4, options=CompensateOptions(limit_v=250.0))
    R = np.concatenate([r.R for r in fast(p, duration_s=0.1)])
    R[:, 2] = 1.5 * np.sin(2 * np.pi * 30 * np.arange(R.shape[0]) / 1e4)  # z moves too
    U_py = np.array([comp.step(r) for r in R])
    U_c, stats = run_c(tmp_path, comp, R)
    assert comp.preview == 2 and np.all(U_c[:2] == 0.0)
    assert np.max(np.abs(U_c - U_py)) <= 1e-9
    assert np.max(np.abs(U_py)) > 50.0  # a real workout, not zeros
    assert stats[4] == comp.stats["commands"] and stats[2] == 0


def test_c_export_of_the_two_passes(tmp_path, ideal_rig):
    """Creep and asymmetry after the modes: both passes, G - 1 and the delayed reference in C too."""
    p = ideal_rig.params
    comp = Streaming(p, MODE_FIRST, sample_rate_hz=1e4, options=CompensateOptions(limit_v=250.0))
    R = np.concatenate([r.R for r in fast(p, duration_s=0.1)])
    U_py = comp.block(R)
    U_c, stats = run_c(tmp_path, comp, R)
    assert comp.preview == 4 and "#define MBW_PASSES 2" in (tmp_path / "mbw_compensator.h").read_text()
    assert np.max(np.abs(U_c - U_py)) <= 1e-9 and np.max(np.abs(U_py)) > 50.0
    assert stats[4] == comp.stats["commands"]


@pytest.mark.parametrize("shape", [(3, 2), (2, 3), (1, 1)])
def test_c_export_of_the_classical_compensator_for_other_shapes(tmp_path, shape):
    rig = rect_rig(*shape)
    p = rig.params
    # 1x1 as diagnose leaves a measured record (SmartHysteresis): creep on the output (gcc once warned there)
    effects = ({"type": "creep", "axes": list(p.outputs), "driver": "output", "gain_per_decade": 0.02,
                "time_constants_s": [0.1, 1.0]},) if shape == (1, 1) else ()
    comp = Streaming(p, effects, sample_rate_hz=1e4, options=CompensateOptions(limit_v=250.0, pinv=True))
    R = lissajous(p).R[:20_000] * 0.5
    U_py = comp.block(R)
    U_c, _ = run_c(tmp_path, comp, R)
    assert np.max(np.abs(U_c - U_py)) <= 1e-9 and np.max(np.abs(U_py)) > 1.0


def test_c_export_is_self_contained(tmp_path, ideal_rig):
    comp = Streaming(ideal_rig.params, EFFECTS, sample_rate_hz=1e4)
    write_c(comp.layout, tmp_path, inputs=("x", "y", "z"), outputs=("x", "y", "z"), provenance={})
    src = (tmp_path / "mbw_compensator.c").read_text()
    assert re.findall(r"#include\s*[<\"]([^>\"]+)", src) == ["math.h", "mbw_compensator.h"]
    assert not re.search(r"\b(malloc|calloc|free|printf|static\s+double\s+\w+\[[^]]*\]\s*;)", src)
    head = (tmp_path / "mbw_compensator.h").read_text()
    assert "#define MBW_PREVIEW 2" in head and "#define MBW_SAMPLE_RATE_HZ 10000.0" in head
