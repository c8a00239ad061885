"""Write the v1 golden files once (mbwpipe 0.1.0). Never rerun for v1: a reader must keep reading them."""
import shutil
from pathlib import Path
import numpy as np
from mbwpipe._io import to_json
from mbwpipe.formats.recording import Experiment, Recording, write_recording
from mbwpipe.formats.params import ParamsFile, params_to_json
from mbwpipe.formats.reference import command_csv
from mbwpipe.formats.metrics import Metrics, metrics_document
from mbwpipe.formats.gap import Gap, gap_document
from mbwpipe.formats.truth import Truth, truth_document
from mbwpipe.formats.blind import BlindResult, blind_document
from mbwpipe.model import BoucWenParams

out = Path("tests/data/golden")
t = np.arange(0, 0.02, 1e-3)
U = np.column_stack([100 * np.sin(2 * np.pi * 50 * t), np.zeros_like(t)])
Y = np.column_stack([0.2 * U[:, 0], 0.01 * U[:, 0]])
e1 = Experiment("sine_a", t, U, Y, kind="sine", info={"frequency_hz": 50.0})
R = 0.5 * Y
e2 = Experiment("run_a", t, U, Y, kind="run", R=R, info={"compensator": "bouc-wen", "reference": "ref"})
rec = Recording(("a", "b"), ("p", "q"), (e1, e2), source="simulated", seed=7,
                provenance={"stage": "golden"}, rig_config='format = "mbwpipe.rig"\n')
write_recording(out / "recording_v1.mcap", rec)
p = BoucWenParams(D=[[0.2, 0.01], [0.0, 0.15]], A=[[0.08, 0.0], [0.0, 0.05]], B=[[0.004, 0.0], [0.0, 0.003]],
                  Gamma=[[0.001, 0.0], [0.0, -0.0005]], inputs=("a", "b"), outputs=("p", "q"))
(out / "params_v1.json").write_text(params_to_json(ParamsFile(p, fit={"transfers": {}}, identifiability={},
    provenance={"stage": "golden"}, effects=({"type": "creep", "axes": ["p"], "gain_per_decade": 0.01},))))
(out / "reference_v1.csv").write_text("# a reference for outputs p, q\nt,y_p,y_q\n0.0,0.0,0.0\n0.001,0.5,-0.25\n0.002,1.0,-0.5\n")
(out / "commands_v1.csv").write_bytes(command_csv(t[:3], U[:3], ("a", "b")))
shutil.copy("mbwpipe/rigs/pt230_94_ideal.toml", out / "rig_v1.toml")
m = Metrics(inputs=("a", "b"), outputs=("p", "q"), definitions="paper Sec. VI-C; branches binned in 100 bins",
            before={"hysteresis": {"p": {"h_um": 1.5, "H_um": 40.0, "ratio_pct": 3.75, "experiment": "sine_a"}},
                    "coupling": {"q<-a": {"H_cpl_um": 2.0, "H_um": None, "ratio_pct": None, "experiment": "sine_a"}}},
            tracking={"ref": {"bouc-wen": {"p": {"rms_um": 0.1, "max_um": 0.3, "ref_range_um": 20.0,
                                                 "rms_pct": 0.5, "max_pct": 1.5}}}},
            saturated_samples={"run_a": 0},
            recordings=({"name": "r.mcap", "sha256": "0" * 64, "source": "simulated"},))
(out / "metrics_v1.json").write_text(to_json(metrics_document(m)))
g = Gap(inputs=("a", "b"), outputs=("p", "q"),
        verdict={"effect": "creep", "effects": ["creep"], "axes": ["p"], "classical_cv_power_over_noise": 9.0,
                 "remaining_excess_power_over_noise": 0.4, "structured_remainder": False},
        candidates={"creep": {"status": "accepted", "explained_fraction": 0.9},
                    "dynamics": {"status": "insufficient excitation", "explained_fraction": None}},
        where={"segments": {"p<-a": {"rising": {"rms_um": 0.05, "rms_over_noise": 2.5, "samples": 100}}},
               "frequency_bands_hz": [[0.0, 1.0], [1.0, None]], "band_rms_um": {"p<-a": [0.04, 0.01]},
               "rate_bins_v_per_s": [0.0, 1.0, None], "rate_rms_um": {"p<-a": [0.05, None]},
               "noise_floor_um": {"p": 0.02, "q": 0.02}},
        heldout={"rms_before_um": {"p": 0.06, "q": 0.02}, "rms_after_um": {"p": 0.025, "q": 0.02},
                 "rms_before_pct": {"p": 0.15, "q": 0.1}, "rms_after_pct": {"p": 0.06, "q": 0.1},
                 "shrinkage": {"p": 0.58, "q": 0.0},
                 "overall": {"rms_before_um": 0.045, "rms_after_um": 0.022, "shrinkage": 0.51},
                 "records": ["sine_a"], "note": "golden"},
        method={"test": "golden"}, augmented={"effects": [{"type": "creep", "axes": ["p"]}], "note": "golden"},
        provenance={"recording": "r.mcap", "recording_sha256": "0" * 64})
(out / "gap_v1.json").write_text(to_json(gap_document(g)))
tr = Truth(seed=4, effect="creep", axes=("p",), magnitude={"gain_per_decade": 0.012}, rig_toml='format = "mbwpipe.rig"\n')
(out / "truth_v1.json").write_text(to_json(truth_document(tr)))
b = BlindResult(suite="standard", seeds=(4, 4),
                score={"trials": 1, "accuracy": 1.0, "false_alarms_on_none": None, "n_none": 0,
                       "per_effect": {"creep": {"trials": 1, "right": 1}},
                       "confusion": {"creep": {"none": 0, "creep": 1}},
                       "heldout_shrinkage": {"median": 0.8, "quartiles": [0.8, 0.8], "values": [0.8]},
                       "smallest_detected": {"creep": {"key": "gain_per_decade", "value": 0.012, "seed": 4}}},
                trials=({"seed": 4, "truth": {"effect": "creep", "axes": ["p"], "magnitude": {"gain_per_decade": 0.012}},
                         "verdict": {"effect": "creep", "effects": ["creep"], "axes": ["p"]}, "right": True,
                         "heldout_shrinkage_truth_axes": 0.8},))
(out / "blind_v1.json").write_text(to_json(blind_document(b)))
