"""Checkpoints round-trip model, optimizer and every random stream; bad files fail clearly."""
from __future__ import annotations

import json
import random
from pathlib import Path

import numpy as np
import pydantic
import pytest
import torch
from torch import nn

from crossview.train.checkpoint import (FORMAT, VERSION, CheckpointError, load_checkpoint, restore_rng,
                                        save_checkpoint)


class TinyNet(nn.Module):
    """A model that, like crossview's, exposes ``.config`` and is rebuilt by ``TinyNet(**config)``."""

    def __init__(self, width: int = 8, dropout: float = 0.25):
        super().__init__()
        self.config = {"width": width, "dropout": dropout}
        self.body = nn.Sequential(nn.Linear(4, width), nn.ReLU(), nn.Dropout(dropout), nn.Linear(width, 1))

    def forward(self, x):
        return self.body(x)


class ToySpec(pydantic.BaseModel):
    method: str = "cross"
    lambda_s: float = 0.5
    frames: list[int] = [0, 3]


def make_run(seed: int = 0):
    torch.manual_seed(seed), np.random.seed(seed), random.seed(seed)
    model = TinyNet()
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-2)
    generators = {"sampler": np.random.default_rng(seed), "augment": torch.Generator().manual_seed(seed + 1)}
    return model, optimizer, generators


def train_steps(model, optimizer, generators, steps: int) -> list[float]:
    """Uses every random stream a real loop uses: numpy sampler, torch generator, global torch
    (dropout), global numpy and python's random."""
    losses = []
    data = torch.linspace(-1, 1, 64 * 4).reshape(64, 4)
    target = data.sum(dim=1, keepdim=True).sin()
    for _ in range(steps):
        index = torch.as_tensor(generators["sampler"].integers(64, size=8))
        noise = torch.randn(8, 4, generator=generators["augment"]) * 0.1
        scale = 1.0 + 0.01 * float(np.random.rand()) + 0.01 * random.random()
        loss = ((model(data[index] * scale + noise) - target[index]) ** 2).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    return losses


def draws(generators) -> list:
    return [random.random(), float(np.random.rand()), torch.rand(3).tolist(),
            generators["sampler"].integers(1 << 30, size=3).tolist(),
            torch.rand(3, generator=generators["augment"]).tolist()]


def test_round_trip_restores_model_optimizer_and_rng(tmp_path):
    model, optimizer, generators = make_run()
    train_steps(model, optimizer, generators, 3)
    path = save_checkpoint(tmp_path / "ckpt.pt", model=model, optimizer=optimizer, spec=ToySpec(), iteration=3,
                           metrics={"iou": np.float32(0.5)}, extra={"priors": np.ones((2, 2), bool)},
                           generators=generators)
    expected = draws(generators)

    ckpt = load_checkpoint(path)
    assert ckpt["format"] == FORMAT and ckpt["version"] == VERSION and ckpt["iteration"] == 3
    assert ckpt["spec"] == {"method": "cross", "lambda_s": 0.5, "frames": [0, 3]}
    assert ckpt["metrics"] == {"iou": 0.5} and type(ckpt["metrics"]["iou"]) is float
    assert torch.equal(ckpt["extra"]["priors"], torch.ones(2, 2, dtype=torch.bool))

    rebuilt = TinyNet(**ckpt["model"]["config"])
    rebuilt.load_state_dict(ckpt["model"]["state"])
    for name, tensor in model.state_dict().items():
        assert torch.equal(rebuilt.state_dict()[name], tensor), name
    optimizer2 = torch.optim.Adam(rebuilt.parameters(), lr=1e-2)
    optimizer2.load_state_dict(ckpt["optimizer"])
    state, state2 = optimizer.state_dict()["state"], optimizer2.state_dict()["state"]
    assert state.keys() == state2.keys() and all(
        torch.equal(state[k]["exp_avg_sq"], state2[k]["exp_avg_sq"]) for k in state)

    # Scramble every stream, then restore: the next draws are those of the uninterrupted run.
    random.seed(99), np.random.seed(99), torch.manual_seed(99)
    fresh = {"sampler": np.random.default_rng(99), "augment": torch.Generator().manual_seed(99)}
    assert draws(fresh) != expected
    restore_rng(ckpt, fresh)
    assert draws(fresh) == expected


def test_resumed_training_reproduces_the_uninterrupted_losses_bit_for_bit(tmp_path):
    model, optimizer, generators = make_run(seed=5)
    uninterrupted = train_steps(model, optimizer, generators, 10)

    model, optimizer, generators = make_run(seed=5)
    first = train_steps(model, optimizer, generators, 5)
    assert first == uninterrupted[:5]
    save_checkpoint(tmp_path / "ckpt.pt", model=model, optimizer=optimizer, spec={"seed": 5}, iteration=5,
                    generators=generators)
    del model, optimizer, generators
    torch.manual_seed(1234), np.random.seed(1234), random.seed(1234)  # a new process starts elsewhere

    ckpt = load_checkpoint(tmp_path / "ckpt.pt")
    model = TinyNet(**ckpt["model"]["config"])
    model.load_state_dict(ckpt["model"]["state"])
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-2)
    optimizer.load_state_dict(ckpt["optimizer"])
    generators = {"sampler": np.random.default_rng(0), "augment": torch.Generator()}
    restore_rng(ckpt, generators)
    resumed = train_steps(model, optimizer, generators, 5)
    assert resumed == uninterrupted[5:]  # exact float equality, not approx


def test_mt19937_and_legacy_numpy_states_survive_weights_only_loading(tmp_path):
    model, optimizer, _ = make_run()
    legacy = {"mt": np.random.Generator(np.random.MT19937(7))}
    save_checkpoint(tmp_path / "c.pt", model=model, optimizer=optimizer, spec={}, iteration=0, generators=legacy)
    expected = legacy["mt"].random(4).tolist()
    ckpt = torch.load(tmp_path / "c.pt", weights_only=True)  # what load_checkpoint relies on
    other = {"mt": np.random.Generator(np.random.MT19937(8))}
    restore_rng(ckpt, other)
    assert other["mt"].random(4).tolist() == expected


def test_truncated_or_corrupted_files_raise_clear_errors(tmp_path):
    model, optimizer, generators = make_run()
    good = save_checkpoint(tmp_path / "good.pt", model=model, optimizer=optimizer, spec={}, iteration=1,
                           generators=generators)
    data = good.read_bytes()

    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="truncated or corrupted") as info:
        load_checkpoint(truncated)
    assert str(truncated) in str(info.value)

    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(bytes(np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8)))
    with pytest.raises(CheckpointError, match="truncated or corrupted"):
        load_checkpoint(garbage)

    with pytest.raises(FileNotFoundError):
        load_checkpoint(tmp_path / "absent.pt")

    ckpt = load_checkpoint(good)
    for key in ("optimizer", "rng"):
        broken = dict(ckpt)
        del broken[key]
        torch.save(broken, tmp_path / "missing.pt")
        with pytest.raises(CheckpointError, match=f"key '{key}': missing") as info:
            load_checkpoint(tmp_path / "missing.pt")
        assert info.value.key == key
    torch.save({**ckpt, "model": {"config": {}}}, tmp_path / "nostate.pt")
    with pytest.raises(CheckpointError, match="'model.state'"):
        load_checkpoint(tmp_path / "nostate.pt")
    torch.save({**ckpt, "format": "something-else"}, tmp_path / "format.pt")
    with pytest.raises(CheckpointError, match="'format'"):
        load_checkpoint(tmp_path / "format.pt")
    torch.save({**ckpt, "version": VERSION + 1}, tmp_path / "version.pt")
    with pytest.raises(CheckpointError, match="newer crossview"):
        load_checkpoint(tmp_path / "version.pt")
    with pytest.raises(CheckpointError, match="rng.generators.other"):
        restore_rng(ckpt, {"other": np.random.default_rng()})


def test_atomic_write_leaves_no_temp_file_and_survives_a_crash(tmp_path, monkeypatch):
    model, optimizer, generators = make_run()
    path = tmp_path / "run" / "checkpoint.pt"
    save_checkpoint(path, model=model, optimizer=optimizer, spec={}, iteration=1, generators=generators)
    save_checkpoint(path, model=model, optimizer=optimizer, spec={}, iteration=2, generators=generators)
    assert [p.name for p in path.parent.iterdir()] == ["checkpoint.pt"]
    assert load_checkpoint(path)["iteration"] == 2

    real_save = torch.save

    def crash_midway(obj, handle, *args, **kwargs):
        handle.write(b"PK\x03\x04 half a zip")  # some bytes reach the disk, then the process dies
        raise KeyboardInterrupt

    monkeypatch.setattr(torch, "save", crash_midway)
    with pytest.raises(KeyboardInterrupt):
        save_checkpoint(path, model=model, optimizer=optimizer, spec={}, iteration=3, generators=generators)
    monkeypatch.setattr(torch, "save", real_save)
    assert [p.name for p in path.parent.iterdir()] == ["checkpoint.pt"]
    assert load_checkpoint(path)["iteration"] == 2  # the previous checkpoint is intact


def test_unstorable_values_are_named(tmp_path):
    model, optimizer, _ = make_run()
    with pytest.raises(CheckpointError, match=r"'extra.sampler'"):
        save_checkpoint(tmp_path / "c.pt", model=model, optimizer=optimizer, spec={}, iteration=0,
                        extra={"sampler": object()})
    with pytest.raises(CheckpointError, match="'spec'"):
        save_checkpoint(tmp_path / "c.pt", model=model, optimizer=optimizer, spec={"f": object()}, iteration=0)
    with pytest.raises(CheckpointError, match="'model.config'"):
        save_checkpoint(tmp_path / "c.pt", model=nn.Linear(2, 2), optimizer=optimizer, spec={}, iteration=0)
    assert not list(tmp_path.iterdir())


def test_a_spec_stored_before_cross_supervision_loads_from_the_checkpoint(tmp_path):
    """Checkpoints store the spec as the dict its run saved: one written before the L_S fields
    became cross_supervision still validates into the spec it was trained with."""
    from crossview.train.spec import ExperimentSpec, spec_from_dict

    old = json.loads((Path(__file__).parent / "data" / "spec-before-cross-supervision.json").read_text())
    old.update(unlabeled_bound="binary", lambda_s=0.6)
    model, optimizer, generators = make_run()
    save_checkpoint(tmp_path / "old.pt", model=model, optimizer=optimizer, spec=old, iteration=1, generators=generators)
    stored = load_checkpoint(tmp_path / "old.pt")["spec"]
    assert stored == old and stored["source_push"] == "labeled"
    spec = spec_from_dict(stored)
    assert spec == ExperimentSpec(rig="rigs/dome", labeled_count=2, lambda_s=0.6,
                                  cross_supervision={"unlabeled_bound": "binary"})
    save_checkpoint(tmp_path / "new.pt", model=model, optimizer=optimizer, spec=spec, iteration=1, generators=generators)
    assert spec_from_dict(load_checkpoint(tmp_path / "new.pt")["spec"]) == spec
