"""Write the v2 golden files of the formats that reached version 2 (mbwpipe 0.1.0). Never rerun for v2."""
from pathlib import Path

from mbwpipe._io import to_json
from mbwpipe.blind import score
from mbwpipe.formats.blind import BlindResult, blind_document
from mbwpipe.formats.truth import Truth, truth_document

out = Path("tests/data/golden")
effects = ({"type": "creep", "variant": "output, 0.5/5/50 s", "axes": ["p"], "magnitude": {"gain_per_decade": 0.012}},
           {"type": "sensor", "variant": "cubic", "axes": ["p", "q"], "magnitude": {"cubic_fraction": 0.03}})
tr = Truth(seed=5, campaign="compound", effects=effects, rig_toml='format = "mbwpipe.rig"\n')
(out / "truth_v2.json").write_text(to_json(truth_document(tr)))
trials = ({"seed": 5, "truth": {"effects": [dict(e) for e in effects]},
           "verdict": {"effect": "creep", "effects": ["creep"], "axes": ["p"]}, "exact": True,
           "heldout_shrinkage": {"creep": 0.7, "sensor": 0.1}},)
b = BlindResult(suite="standard", campaign="compound", seeds=(5, 5), score=score(trials), trials=trials)
(out / "blind_v2.json").write_text(to_json(blind_document(b)))

# mbwpipe.gap 2 (added when the gap format reached version 2): the v1 file's sections, with forms, per-effect
# axes and the attribution
from mbwpipe.formats.gap import Gap, gap_document, read_gap  # noqa: E402

v1 = read_gap(out / "gap_v1.json")
verdict = {"effect": "creep", "effects": ["creep", "asymmetry"], "forms": {"creep": "output", "asymmetry":
           "input, cubic"}, "effect_axes": {"creep": ["p"], "asymmetry": ["p", "q"]}, "axes": ["p", "q"],
           "classical_cv_power_over_noise": 9.0, "remaining_excess_power_over_noise": 0.4,
           "structured_remainder": False}
attribution = {"classical_excess_power_over_noise": 8.0, "shares": {"creep": 0.6, "asymmetry": 0.35},
               "remaining_share": 0.05, "method": "Shapley values"}
g = Gap(inputs=v1.inputs, outputs=v1.outputs, verdict=verdict, candidates=v1.candidates, attribution=attribution,
        where=v1.where, heldout=v1.heldout, method=v1.method, augmented=v1.augmented, provenance=v1.provenance)
(out / "gap_v2.json").write_text(to_json(gap_document(g)))

# mbwpipe.recording 2 (added by mbwpipe 0.10.0 when the recording format reached version 2; run this section
# alone): the v1 file's experiments (period 0) and a third one, a 200 Hz sine at 1 kHz: 4 periods of 5 samples
import numpy as np  # noqa: E402

from mbwpipe.formats.recording import Experiment, Recording, read_recording, write_recording  # noqa: E402

r1 = read_recording(out / "recording_v1.mcap")
t = r1.experiments[0].t
U = np.column_stack([10 * np.sin(2 * np.pi * 200 * t), np.zeros_like(t)])
e3 = Experiment("periodic_a", t, U, 0.2 * U, excited=("a",), kind="sine", period_samples=5)
rec = Recording(r1.inputs, r1.outputs, r1.experiments + (e3,), source=r1.source, seed=r1.seed,
                provenance=r1.provenance, rig_config=r1.rig_config)
write_recording(out / "recording_v2.mcap", rec)
