"""`skill train` against the vectorised numpy peer (../shared/bench/np_tpgmm.py, a script the
tests run, not a document: the recipe of docs/formats.md) on data sets like the hidden ones:
3-D, 3 frames, 4-5 components, generated here by `skill synth`. Skipped, with the reason
printed, when ../shared/bench is absent (a failure under CI=true: conftest.skip_or_fail)."""
import importlib.util
import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
PEER = ROOT.parent / "shared" / "bench" / "np_tpgmm.py"
SKILL = Path(os.environ.get("SKILL_BIN", ROOT / "target" / "release" / "skill"))


def peer(skip_or_fail):
    if not PEER.exists():
        skip_or_fail(f"numpy peer not found at {PEER}")
    spec = importlib.util.spec_from_file_location("np_tpgmm", PEER)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("dim,components,seed", [(3, 4, 11), (3, 5, 12), (3, 5, 13), (2, 4, 14)])
def test_em_matches_numpy_peer(tmp_path, skip_or_fail, dim, components, seed):
    np_tpgmm = peer(skip_or_fail)
    demos = tmp_path / "d.demos.json"
    model = tmp_path / "m.model.json"
    subprocess.run([SKILL, "synth", "--dim", str(dim), "--demos", "5", "--seed", str(seed), "-o", demos], check=True)
    subprocess.run([SKILL, "train", demos, "--components", str(components), "-o", model], check=True)
    ours = json.loads(model.read_text())
    kp = 100.0
    X = np_tpgmm.load(demos, kp, (2 * kp) ** 0.5)
    priors, mu, sigma, ll = np_tpgmm.em(X, components)
    print(f"D={dim} K={components}: {len(ll)} iterations, LL {ll[-1]:.6f}")
    assert ours["iterations"] == len(ll)
    assert abs(ours["log_likelihood"] - ll[-1]) < 1e-6
    for name, theirs in [("priors", priors), ("mu", mu), ("sigma", sigma)]:
        diff = np.max(np.abs(np.asarray(ours[name]) - theirs))
        print(f"  {name}: max |skill - numpy| = {diff:.1e}")
        assert diff < 1e-6, f"{name} differs by {diff}"
