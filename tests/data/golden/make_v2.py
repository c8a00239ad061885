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
