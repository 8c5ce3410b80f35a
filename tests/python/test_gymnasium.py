"""examples/gymnasium_eval.py runs walker checkpoints and exports in Gymnasium's Walker2d-v4,
whose observation is walker's: 17 numbers, in walker's order."""

import re
import subprocess
import sys
from pathlib import Path

import numpy as np

from conftest import walker

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "examples"))
import gymnasium_eval as ge  # noqa: E402


def test_observation_layout_is_walkers(tiny_run, tmp_path):
    walker("export", tiny_run / "checkpoints" / "final.safetensors", "-o", "p.safetensors",
           cwd=tmp_path)
    exported = ge.Policy.load(tmp_path / "p.safetensors").obs_layout
    env = ge.make_env(reset_noise_scale=0.0)
    assert len(exported) == 17
    assert ge.obs_layout(env) == exported
    # At rest, without reset noise: rootz 1.25 first, then 16 zeros (angles and velocities).
    obs, _ = env.reset(seed=0)
    assert obs.shape == (17,)
    np.testing.assert_allclose(obs, [1.25] + [0.0] * 16)


def run_example(path, episodes):
    out = subprocess.run([sys.executable, str(ROOT / "examples" / "gymnasium_eval.py"), str(path),
                          "-n", str(episodes)], capture_output=True, text=True, check=True).stdout
    returns = [float(r) for r in re.findall(r"episode \d+: return (-?[\d.]+)", out)]
    assert len(returns) == episodes and "95% CI" in out, out
    return returns


def test_example_runs_a_checkpoint_and_its_export_alike(tiny_run, tmp_path):
    ckpt = tiny_run / "checkpoints" / "final.safetensors"
    walker("export", ckpt, "-o", "p.safetensors", cwd=tmp_path)
    a = run_example(ckpt, 3)
    b = run_example(tmp_path / "p.safetensors", 3)
    # Same episodes (reset seeds 0, 1, 2); float32 export against float64 checkpoint weights.
    np.testing.assert_allclose(a, b, rtol=1e-3)


def test_issue_27_9_example_runs_an_onnx_export_and_refuses_other_files(tiny_run, tmp_path):
    """Issue 27 #9: an ONNX export crashed the example with a raw UnicodeDecodeError."""
    ckpt = tiny_run / "checkpoints" / "final.safetensors"
    walker("export", ckpt, "-o", "p.onnx", cwd=tmp_path)
    a = run_example(ckpt, 2)
    b = run_example(tmp_path / "p.onnx", 2)
    np.testing.assert_allclose(a, b, rtol=1e-3)
    (tmp_path / "c.toml").write_text('[run]\nname = "x"\n')
    out = subprocess.run([sys.executable, str(ROOT / "examples" / "gymnasium_eval.py"),
                          str(tmp_path / "c.toml")], capture_output=True, text=True)
    assert out.returncode != 0
    assert "Traceback" not in out.stderr, out.stderr
    assert out.stderr.startswith(f"error: {tmp_path / 'c.toml'}: not a safetensors file"), out.stderr
