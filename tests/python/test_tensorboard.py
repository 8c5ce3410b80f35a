"""TensorBoard's own reader loads walker's event files: every metrics.csv value, at its step."""

import csv
import math

from conftest import TINY, walker
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

# walker's column -> tag rule (src/tensorboard.rs).
TRAIN = {"update", "env_steps", "episodes", "return_mean", "return_min", "return_max",
         "length_mean", "diverged"}
PERF = {"wall_seconds", "steps_per_s", "sim_seconds", "learn_seconds", "comm_seconds"}


def tag(column):
    if column.startswith("eval_"):
        return f"eval/{column[5:]}"
    if column in TRAIN:
        return f"train/{column}"
    if column in PERF:
        return f"perf/{column}"
    if column.endswith("_loss"):
        return f"loss/{column[:-5]}"
    return f"learner/{column}"


def load(run_dir):
    acc = EventAccumulator(str(run_dir), size_guidance={"scalars": 0})
    acc.Reload()
    return acc


def rows(run_dir):
    with open(run_dir / "metrics.csv") as f:
        return list(csv.DictReader(f))


def value(row, column):
    """A cell as a number; an empty one (the evaluation's, in a row without one) is NaN."""
    return float(row[column] or "nan")


def check_scalars(run_dir):
    acc = load(run_dir)
    table = rows(run_dir)
    tags = set(acc.Tags()["scalars"])
    for column in table[0]:
        finite = [(int(r["env_steps"]), value(r, column)) for r in table
                  if math.isfinite(value(r, column))]
        if not finite:
            assert tag(column) not in tags
            continue
        assert tag(column) in tags, f"{column} has no tag in {sorted(tags)}"
        got = [(e.step, e.value) for e in acc.Scalars(tag(column))]
        assert [s for s, _ in got] == [s for s, _ in finite], column
        for (_, v), (_, want) in zip(got, finite):
            # Scalars are float32; the CSV rounds the timings itself (steps_per_s to 0.1).
            slack = 0.051 if column in PERF else 0.0
            assert math.isclose(v, want, rel_tol=1e-6, abs_tol=slack), (column, v, want)
    return acc


def test_every_metric_is_a_scalar_at_its_step(tiny_run):
    acc = check_scalars(tiny_run)
    assert len(acc.Tags()["scalars"]) >= 20
    assert [e.step for e in acc.Scalars("train/return_mean")][-1] == 512


def test_resumed_run_continues_with_monotonic_steps(tmp_path):
    (tmp_path / "tiny.toml").write_text(TINY)
    walker("train", "--config", "tiny.toml", cwd=tmp_path)
    run = tmp_path / "runs" / "tiny"
    # Resume from the middle: the first session's events past 256 steps are orphans.
    walker("train", "--resume", run / "checkpoints" / "step-000000000256.safetensors",
           "--steps", "768", cwd=tmp_path)
    assert len(list(run.glob("events.out.tfevents.*"))) == 2
    acc = check_scalars(run)
    steps = [e.step for e in acc.Scalars("loss/value")]
    assert steps == [128, 256, 384, 512, 640, 768]


def test_evaluation_during_training_is_tagged_eval(tmp_path):
    """Issue 27: with [run] eval_every on, the evaluation's columns are `eval/...` scalars at
    the steps of the updates that evaluated, and nowhere else."""
    (tmp_path / "tiny.toml").write_text(TINY)
    walker("train", "--config", "tiny.toml", "--set", "run.eval_every=2",
           "--set", "run.eval_episodes=2", cwd=tmp_path)
    acc = check_scalars(tmp_path / "runs" / "tiny")
    tags = set(acc.Tags()["scalars"])
    assert {"eval/return_mean", "eval/return_std", "eval/length_mean"} <= tags, sorted(tags)
    assert [e.step for e in acc.Scalars("eval/return_mean")] == [256, 512]


def test_config_is_text_and_hparams_session(tiny_run):
    """Issue 27: the resolved config as the text plugin's `config`, and the HParams plugin's
    session record with every key, as TensorBoard's own parsers read them."""
    import tomllib

    from tensorboard.plugins.hparams import metadata as hp_metadata

    acc = EventAccumulator(str(tiny_run), size_guidance={"tensors": 0})
    acc.Reload()
    config = tomllib.loads((tiny_run / "config.toml").read_text())
    text = acc.Tensors("config")[0].tensor_proto.string_val[0].decode()
    assert tomllib.loads("\n".join(l[4:] for l in text.splitlines())) == config
    assert "config" in acc.PluginTagToContent("text")
    content = acc.PluginTagToContent("hparams")["_hparams_/session_start_info"]
    info = hp_metadata.parse_session_start_info_plugin_data(content)
    hp = info.hparams
    assert hp["algo"].string_value == "ppo"
    assert hp["ppo.lr"].number_value == config["ppo"]["lr"]
    assert hp["run.envs"].number_value == 2
    assert hp["ppo.norm_adv"].bool_value == config["ppo"]["norm_adv"]
    assert hp["policy.hidden"].string_value == "[16, 16]"

    def leaves(t, prefix=""):
        for k, v in t.items():
            if isinstance(v, dict):
                yield from leaves(v, f"{prefix}{k}.")
            else:
                yield f"{prefix}{k}"

    assert set(hp.keys()) == set(leaves(config))
    assert info.start_time_secs > 0


def test_hparams_plugin_lists_the_session(tiny_run):
    """The HParams plugin's backend builds its experiment from walker's session record: the
    run is a session group whose hparams are the config's keys."""
    from tensorboard.backend.event_processing import plugin_event_multiplexer as em
    from tensorboard.plugins.hparams import backend_context

    mux = em.EventMultiplexer()
    mux.AddRunsFromDirectory(str(tiny_run.parent))
    mux.Reload()
    infos = backend_context.Context(_FakeTbContext(mux))._compute_hparam_infos(
        mux.PluginRunToTagToContent("hparams"))
    names = {i.name for i in infos}
    assert {"ppo.lr", "run.envs", "algo"} <= names, names


class _FakeTbContext:
    """Just what the HParams backend context reads of TensorBoard's context."""

    def __init__(self, mux):
        self.multiplexer = mux
        self.data_provider = None
        self.flags = None
