#!/usr/bin/env python3
"""Run a walker policy in Gymnasium's Walker2d-v4 and print its returns.

    python examples/gymnasium_eval.py runs/<run>/checkpoints/final.safetensors [-n 20] [--seed 0]
    python examples/gymnasium_eval.py policy.safetensors      # from `walker export -o policy.safetensors`
    python examples/gymnasium_eval.py policy.onnx             # from `walker export -o policy.onnx`

Needs only NumPy and `gymnasium[mujoco]` (and onnxruntime for an ONNX export, which holds the
normaliser, the MLP and the control range in one graph): the safetensors file is parsed here (an 8-byte header
length, a JSON header, raw little-endian tensors). The policy is walker's deterministic one, as
`walker eval` runs it: observation normaliser (clipped to +-obs_clip), the MLP's mean action, then
the control range. Walker2d-v4's observation is walker's (qpos[1:] then qvel clipped to +-10, 17
numbers in the same order), so the weights apply unchanged.
"""

import argparse
import json
import math
import struct
import sys
import tomllib

import numpy as np

DTYPES = {"F64": "<f8", "F32": "<f4", "U64": "<u8", "I64": "<i8"}


def load_safetensors(path):
    """(tensors by name as NumPy arrays, metadata dict) of a safetensors file; exits with one
    line naming the file when it is not one."""
    try:
        with open(path, "rb") as f:
            data = f.read()
    except OSError as e:
        raise SystemExit(f"error: {path}: cannot read it: {e.strerror}")
    try:
        (n,) = struct.unpack("<Q", data[:8])
        if n > len(data) - 8:
            raise ValueError("header longer than the file")
        header = json.loads(data[8:8 + n])
    except (struct.error, ValueError, UnicodeDecodeError):
        raise SystemExit(f"error: {path}: not a safetensors file (a walker checkpoint or "
                         "`walker export -o x.safetensors`); an .onnx export runs with onnxruntime")
    meta = header.pop("__metadata__", {})
    body = data[8 + n:]
    tensors = {}
    for name, t in header.items():
        lo, hi = t["data_offsets"]
        tensors[name] = np.frombuffer(body[lo:hi], dtype=DTYPES[t["dtype"]]).reshape(t["shape"])
    return tensors, meta


class Policy:
    """walker's deterministic policy: normaliser, mean-action MLP, control range."""

    def __init__(self, layers, activation, obs_mean, obs_std, obs_clip, low, high, obs_layout):
        self.layers = layers  # [(W [in, out], b [out])]: x @ W + b
        self.act = np.tanh if activation == "tanh" else (lambda x: np.maximum(x, 0.0))
        self.obs_mean, self.obs_std, self.obs_clip = obs_mean, obs_std, obs_clip
        self.low, self.high = low, high
        self.obs_layout = obs_layout  # names of the 17 observation entries, or None

    @classmethod
    def load(cls, path, low=None, high=None):
        """From a walker checkpoint or a `walker export` safetensors file. A checkpoint does not
        hold the control range: pass the env's (`low`, `high`)."""
        t, meta = load_safetensors(path)
        f64 = lambda x: np.asarray(x, dtype=np.float64)
        n = sum(1 for k in t if k.startswith("policy.l") and k.endswith(".weight"))
        layers = [(f64(t[f"policy.l{i}.weight"]), f64(t[f"policy.l{i}.bias"])) for i in range(n)]
        fmt = meta.get("format")
        if fmt == "walker-policy":
            return cls(layers, meta["activation"], f64(t["obs_norm.mean"]), f64(t["obs_norm.std"]),
                       float(meta["obs_clip"]), f64(t["action.low"]), f64(t["action.high"]),
                       meta["obs_layout"].split(","))
        if fmt == "walker-checkpoint":
            config = tomllib.loads(meta["config"])
            activation = config.get("policy", {}).get("activation", "tanh")
            std = np.sqrt(f64(t["obs_norm.var"]) + 1e-8)  # walker's ObsNormalizer: eps 1e-8, clip 10
            return cls(layers, activation, f64(t["obs_norm.mean"]), std, 10.0,
                       f64(low), f64(high), None)
        raise SystemExit(f"error: {path}: not a walker checkpoint or export (format {fmt!r})")

    def __call__(self, obs):
        x = np.clip((np.asarray(obs, np.float64) - self.obs_mean) / self.obs_std,
                    -self.obs_clip, self.obs_clip)
        for i, (w, b) in enumerate(self.layers):
            x = x @ w + b
            if i < len(self.layers) - 1:
                x = self.act(x)
        return np.clip(x, self.low, self.high)


class OnnxPolicy:
    """A `walker export -o x.onnx` graph run by onnxruntime: raw observation in, action out."""

    obs_layout = None

    def __init__(self, path):
        try:
            import onnxruntime as ort
        except ImportError:
            raise SystemExit(f"error: {path}: an ONNX export runs with onnxruntime, which is not "
                             "installed (pip install onnxruntime); or export .safetensors instead")
        try:
            self.session = ort.InferenceSession(str(path))
        except Exception as e:  # onnxruntime raises its own exception types
            raise SystemExit(f"error: {path}: onnxruntime cannot load it: {e}")

    def __call__(self, obs):
        x = np.asarray(obs, np.float32).reshape(1, -1)
        return self.session.run(["action"], {"obs": x})[0][0].astype(np.float64)


def load_policy(path, low, high):
    """A checkpoint, a safetensors export or an ONNX export, by its extension."""
    if str(path).lower().endswith(".onnx"):
        return OnnxPolicy(path)
    return Policy.load(path, low, high)


def make_env(**kwargs):
    import gymnasium as gym
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # v4's deprecation notice: v4 is walker's convention
        return gym.make("Walker2d-v4", **kwargs)


def obs_layout(env):
    """Walker2d-v4's observation entries, named as walker names them."""
    m = env.unwrapped.model
    joints = [m.joint(j) for j in range(m.njnt)]
    qpos = {int(j.qposadr[0]): j.name for j in joints}
    qvel = {int(j.dofadr[0]): j.name for j in joints}
    return [f"qpos.{qpos[i]}" for i in range(1, m.nq)] + [f"qvel.{qvel[i]}" for i in range(m.nv)]


def run_episodes(policy, episodes, seed, env=None, record=None):
    """Returns and lengths of `episodes` episodes, reset with seeds seed, seed+1, ...
    `record`, if a list, receives every observation the policy saw."""
    env = env or make_env()
    returns, lengths = [], []
    for e in range(episodes):
        obs, _ = env.reset(seed=seed + e)
        total, steps, done = 0.0, 0, False
        while not done:
            if record is not None:
                record.append(obs)
            obs, r, terminated, truncated, _ = env.step(policy(obs))
            total += r
            steps += 1
            done = terminated or truncated
        returns.append(total)
        lengths.append(steps)
    return returns, lengths


def mean_ci95(xs):
    """Mean and the half-width of its 95% confidence interval (normal, 1.96 s/sqrt(n))."""
    xs = np.asarray(xs, np.float64)
    if len(xs) < 2:
        return float(xs.mean()), math.nan
    return float(xs.mean()), float(1.96 * xs.std(ddof=1) / math.sqrt(len(xs)))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("policy", help="a walker checkpoint, or a `walker export` .safetensors or .onnx file")
    ap.add_argument("-n", "--episodes", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0, help="reset seed of the first episode")
    a = ap.parse_args(argv)
    env = make_env()
    policy = load_policy(a.policy, env.action_space.low, env.action_space.high)
    if policy.obs_layout is not None and policy.obs_layout != obs_layout(env):
        sys.exit(f"error: {a.policy}: observation layout {policy.obs_layout} is not "
                 f"Walker2d-v4's {obs_layout(env)}")
    returns, lengths = run_episodes(policy, a.episodes, a.seed, env)
    for i, (r, n) in enumerate(zip(returns, lengths)):
        print(f"episode {i}: return {r:.1f}, length {n}")
    m, ci = mean_ci95(returns)
    print(f"Walker2d-v4, {a.episodes} episodes: mean return {m:.1f} +- {ci:.1f} (95% CI), "
          f"mean length {np.mean(lengths):.0f}")


if __name__ == "__main__":
    main()
