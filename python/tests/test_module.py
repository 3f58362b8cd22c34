"""The Python module against the `dnd` executable: the same estimates as `dnd eval`, the same errors.

Run by CTest (python_module) with PYTHONPATH at build/python and DND_EXECUTABLE, DND_SOURCE_DIR set.
"""
import csv
import os
import subprocess

import pytest
import torch

import dnd

DND = os.environ.get("DND_EXECUTABLE", "build/dnd")
SOURCE = os.environ.get("DND_SOURCE_DIR", ".")
SMOKE = os.path.join(SOURCE, "configs", "disk", "smoke.yaml")


def run(*args):
    subprocess.run([DND, *args, "--threads", "1"], check=True, capture_output=True)


@pytest.fixture(scope="module")
def disk_run(tmp_path_factory):
    """A disk smoke checkpoint (DnD, stage 1, 8 steps), its data and `dnd eval` of its test split."""
    root = tmp_path_factory.mktemp("disk")
    overrides = [f"disk.data.dir={root / 'data'}", f"train.run_dir={root / 'run'}"]
    run("generate-disks", SMOKE, *overrides)
    run("train", SMOKE, *overrides, "--quiet")
    checkpoint = str(root / "run" / "checkpoints" / "latest.pt")
    run("eval", checkpoint, "--split", "test", "--out", str(root / "eval"))
    return {"root": root, "data": str(root / "data"), "checkpoint": checkpoint, "eval": root / "eval"}


def batch_of(sequences, first):
    """The test split as `dnd eval` batches it: frames (T, B, 3, S, S), initial (B, 4) at `first`."""
    trajectories = [sequences[i] for i in range(len(sequences))]
    frames = torch.stack([t["frames"] for t in trajectories], 1)
    initial = torch.stack([torch.cat([t["position"][first], t["velocity"][first]]) for t in trajectories], 0)
    return frames, initial


def test_run_equals_dnd_eval(disk_run):
    f = dnd.load_filter(disk_run["checkpoint"], split="test")
    assert f.name == "dnd"
    sequences = dnd.DiskSequences(disk_run["data"], "test")
    assert len(sequences) == 2
    frames, initial = batch_of(sequences, f.first_time)
    means = f.run(frames, initial)
    assert means.shape[:2] == frames.shape[:2]
    with open(disk_run["eval"] / "frames.csv") as rows:
        checked = 0
        for row in csv.DictReader(rows):
            t, b = int(row["t"]), int(row["trajectory"])
            if t < f.first_time:
                continue
            for axis, name in ((0, "estimate_x"), (1, "estimate_y")):
                assert abs(means[t, b, axis].item() - float(row[name])) < 1e-3, (t, b, name)
            checked += 1
    assert checked == 2 * (frames.shape[0] - f.first_time)


def test_step_by_step_equals_run(disk_run):
    sequences = dnd.DiskSequences(disk_run["data"], "test")
    offline = dnd.load_filter(disk_run["checkpoint"], split="test")
    online = dnd.load_filter(disk_run["checkpoint"], split="test")
    frames, initial = batch_of(sequences, offline.first_time)
    means = offline.run(frames, initial)
    online.reset(initial)
    for t in range(frames.shape[0]):
        belief = online.step(frames[t])
        if t >= online.first_time:
            assert torch.allclose(belief["mean"], means[t], atol=1e-4), t
    assert belief["covariance"] is None


def test_sequences_and_the_process_model(disk_run):
    sequences = dnd.DiskSequences(disk_run["data"], "test")
    t = sequences[-1]
    assert t["frames"].dtype == torch.uint8 and t["frames"].shape[1] == 3
    assert t["position"].shape == (sequences.frames, 2)
    with pytest.raises(IndexError):
        sequences[2]
    # Dead reckoning moves the initial position by the velocity each frame: x_t = x_t0 + (t - t0) v.
    f = dnd.load_filter(disk_run["checkpoint"], filter="dead_reckoning", split="test")
    frames, initial = batch_of(sequences, f.first_time)
    means = f.run(frames, initial)
    last = frames.shape[0] - 1
    expected = initial[:, :2] + (last - f.first_time) * initial[:, 2:]
    assert torch.allclose(means[last, :, :2], expected, atol=1e-3)


def test_errors_arrive_with_the_executables_message(disk_run, tmp_path):
    missing = str(tmp_path / "missing.pt")
    with pytest.raises(dnd.Error) as raised:
        dnd.load_filter(missing)
    cli = subprocess.run([DND, "eval", missing], capture_output=True, text=True)
    assert cli.returncode != 0
    assert cli.stderr.strip() == "error: " + str(raised.value)
    assert missing in str(raised.value)
    with pytest.raises(dnd.Error, match="train.steps"):
        dnd.config.load(SMOKE, ["train.steps=-1"])
    assert isinstance(raised.value, RuntimeError)


def test_tensors_cross_without_copies():
    frames = torch.zeros(4, 3, 8, 8, dtype=torch.uint8)
    for t in (frames, frames.transpose(2, 3), frames[1:], torch.randn(5, 2)):
        back = dnd.passthrough(t)
        assert back is t and back.data_ptr() == t.data_ptr()


def test_config_and_generators(tmp_path):
    text = dnd.config.load(SMOKE, ["train.steps=3"])
    assert "steps: 3" in text
    folder = dnd.generate_disks(SMOKE, [f"disk.data.dir={tmp_path / 'data'}"], split="test")
    assert len(dnd.DiskSequences(folder, "test")) == 2


def module_with_state(weights):
    """A torch.nn.Module whose state_dict() holds `weights` under the same names (the tree of submodules the
    dotted names imply), so that torch.save(module.state_dict()) writes what a training script's model would."""
    root = torch.nn.Module()
    for name, tensor in weights.items():
        *path, leaf = name.split(".")
        module = root
        for part in path:
            if part not in module._modules:
                module.add_module(part, torch.nn.Module())
            module = module._modules[part]
        module.register_parameter(leaf, torch.nn.Parameter(tensor.clone()))
    return root


def test_import_of_a_state_dict_as_python_saves_it(disk_run, tmp_path):
    """`dnd import` of torch.save(model.state_dict()) (an OrderedDict with _metadata) and of a dict holding
    it: the imported checkpoint evaluates as the checkpoint the weights came from (its EMA weights)."""
    original = torch.load(disk_run["checkpoint"])
    config = tmp_path / "config.yaml"
    config.write_text(original["config"])
    state = module_with_state(original["ema"]).state_dict()
    assert hasattr(state, "_metadata")
    torch.save(state, tmp_path / "official.pt")
    torch.save({"model": state, "epoch": 3}, tmp_path / "holding.pt")
    for name in ("official", "holding"):
        imported = str(tmp_path / f"{name}_imported.pt")
        subprocess.run([DND, "import", str(tmp_path / f"{name}.pt"), imported, "--config", str(config)],
                       check=True, capture_output=True)
        out = tmp_path / f"{name}_eval"
        run("eval", imported, "--split", "test", "--out", str(out))
        assert (out / "frames.csv").read_text() == (disk_run["eval"] / "frames.csv").read_text()
    f = dnd.load_filter(imported, split="test")
    g = dnd.load_filter(disk_run["checkpoint"], split="test")
    frames, initial = batch_of(dnd.DiskSequences(disk_run["data"], "test"), f.first_time)
    assert torch.equal(f.run(frames, initial), g.run(frames, initial))
