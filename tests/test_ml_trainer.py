"""Trainer: determinism, exact resume, checkpoints without pickle, 2-process DDP (issue 5)."""

from __future__ import annotations

import json
import os
import socket
from pathlib import Path

import pytest
import torch
import torch.multiprocessing as mp

from helpers.ml_data import tiny_windows
from uahl.errors import DataError
from uahl.ml import checkpoint as ckpt
from uahl.ml.registry import make_config
from uahl.ml.train_loop import LOG_COLUMNS
from uahl.ml.trainer import TrainConfig, train

WINDOW = {"encoder_length": 20, "context_length": 5}
TINY = {"d_model": 16, "n_heads": 2, "d_ff": 32, **WINDOW}


pytestmark = pytest.mark.usefixtures("one_thread")



def _cfg(**kw):
    return TrainConfig(
        **{"epochs": 2, "batch_size": 32, "learning_rate": 1e-3, "progress": False, **kw}
    )


def _run(tmp, name="informer_star", resume=False, model_kw=None, **kw):
    train_ds, val_ds, norm = tiny_windows()
    model_cfg = make_config(name, "compact", **(model_kw if model_kw is not None else TINY))
    return train(
        name,
        model_cfg,
        train_ds,
        val_ds,
        normalizer=norm,
        out_dir=tmp,
        config=_cfg(**kw),
        resume=resume,
    )


def _equal_states(a, b):
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k


def test_same_seed_same_losses_and_weights(tmp_path):
    a = _run(tmp_path / "a")
    b = _run(tmp_path / "b")
    assert [h["train_loss"] for h in a.history] == [h["train_loss"] for h in b.history]
    assert [h["val_loss"] for h in a.history] == [h["val_loss"] for h in b.history]
    _equal_states(a.final_state, b.final_state)
    c = _run(tmp_path / "c", seed=1)
    assert c.history[0]["train_loss"] != a.history[0]["train_loss"]
    assert a.history[1]["train_loss"] < a.history[0]["train_loss"]  # it learns


def test_resume_after_one_epoch_equals_straight_training(tmp_path):
    straight = _run(tmp_path / "straight", epochs=2)
    _run(tmp_path / "resumed", epochs=1)
    resumed = _run(tmp_path / "resumed", epochs=2, resume=True)
    _equal_states(straight.final_state, resumed.final_state)
    assert [h["train_loss"] for h in resumed.history] == [h["train_loss"] for h in straight.history]
    rows = (tmp_path / "resumed" / "train_log.csv").read_text().splitlines()
    assert rows[0].split(",") == list(LOG_COLUMNS) and len(rows) == 3


def test_interrupt_mid_epoch_loses_nothing(tmp_path):
    straight = _run(tmp_path / "straight", epochs=2, model_kw=WINDOW, name="rann")

    def interrupt(step):
        if step == 3:
            raise KeyboardInterrupt

    train_ds, val_ds, norm = tiny_windows()
    model_cfg = make_config("rann", "compact", **WINDOW)
    with pytest.raises(KeyboardInterrupt):
        train(
            "rann",
            model_cfg,
            train_ds,
            val_ds,
            normalizer=norm,
            out_dir=tmp_path / "cut",
            config=_cfg(epochs=2),
            on_step=interrupt,
        )
    state = json.loads((tmp_path / "cut" / "last" / "state.json").read_text())
    assert (state["epoch"], state["step"]) == (0, 3)
    resumed = _run(tmp_path / "cut", epochs=2, model_kw=WINDOW, name="rann", resume=True)
    _equal_states(straight.final_state, resumed.final_state)


class _Payload:
    """Unpickling this creates a marker file: proof that a loader unpickled."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (self.marker,))


def test_checkpoint_files_load_without_pickle(tmp_path, monkeypatch):
    import pickle

    result = _run(tmp_path / "run", epochs=1)
    out = result.out_dir
    for f in ("model.safetensors", "config.json", "normalizer.json", "train_log.csv"):
        assert (out / f).is_file()
    for f in ("optimizer.safetensors", "rng.safetensors", "state.json"):
        assert (out / "last" / f).is_file()

    def refuse(*args, **kwargs):
        raise AssertionError("a checkpoint loader unpickled")

    with monkeypatch.context() as m:  # loading the model and the resume state: no pickle
        for name in ("load", "loads", "Unpickler"):
            m.setattr(pickle, name, refuse)
        m.setattr(torch, "load", refuse)
        ckpt.load_model(out)
        ckpt.load_training_state(out / "last")
    model, norm, meta = ckpt.load_model(out)
    assert meta["model"] == "informer_star" and meta["config"]["d_model"] == 16
    assert float(model.target_scale) == pytest.approx(norm.target_std)
    # A file that is not safetensors is refused instead of being unpickled.
    (out / "model.safetensors").write_bytes(b"\x80\x04not a safetensors file")
    with pytest.raises(DataError, match="not a readable safetensors file"):
        ckpt.load_model(out)
    marker = tmp_path / "unpickled"
    (out / "model.safetensors").write_bytes(pickle.dumps(_Payload(marker)))
    with pytest.raises(DataError, match="not a readable safetensors file"):
        ckpt.load_model(out)
    assert not marker.exists()


def test_optimizer_state_round_trip():
    model = torch.nn.Linear(3, 2)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    model(torch.randn(4, 3)).sum().backward()
    opt.step()
    tensors, meta = ckpt.optimizer_to_tensors(opt)
    meta = json.loads(json.dumps(meta))
    opt2 = torch.optim.Adam(model.parameters(), lr=1e-3)
    ckpt.optimizer_from_tensors(opt2, tensors, meta)
    for (_, a), (_, b) in zip(
        opt.state_dict()["state"].items(), opt2.state_dict()["state"].items(), strict=True
    ):
        for key in a:
            assert torch.equal(torch.as_tensor(a[key]), torch.as_tensor(b[key]))


# ------------------------------------------------------------------ data parallel


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _global_batch_gradients(model_cfg, batch, info):
    """Gradients of the global batch mean loss, computed the way the trainer does, in
    float64 so that the comparison tests the algebra, not float32 summation order."""
    from uahl.ml.distributed import convert_global_batchnorm, shard
    from uahl.ml.registry import build_model

    torch.manual_seed(0)
    model = build_model("informer_star", model_cfg)
    model.set_target_scaling(0.0, 0.02)
    model.set_key_generator(torch.Generator().manual_seed(1))
    model = model.double()
    batch = {k: v.double() if v.is_floating_point() else v for k, v in batch.items()}
    net = model
    if info.active:
        model = convert_global_batchnorm(model)
        net = torch.nn.parallel.DistributedDataParallel(model)
    rows = shard(torch.arange(batch["y"].shape[0]), info)
    local = {k: v[rows] for k, v in batch.items()}
    losses = model.sample_losses(net(local), local["y"])
    (losses.sum() * info.world_size / batch["y"].shape[0]).backward()
    return {n: p.grad.clone() for n, p in model.named_parameters()}


def _ddp_worker(rank: int, world: int, port: int, out: str) -> None:
    from uahl.ml.distributed import init_distributed

    os.environ.update(
        {
            "MASTER_ADDR": "127.0.0.1",
            "MASTER_PORT": str(port),
            "RANK": str(rank),
            "WORLD_SIZE": str(world),
            "LOCAL_RANK": str(rank),
        }
    )
    torch.set_num_threads(1)
    info = init_distributed("cpu")
    train_ds, _, _ = tiny_windows()
    model_cfg = make_config("informer_star", "compact", **{**TINY, "dropout": 0.0})
    grads = _global_batch_gradients(model_cfg, train_ds.get_batch(torch.arange(64)), info)
    result = _run(Path(out) / "ddp", model_kw={**TINY, "dropout": 0.0}, epochs=2, batch_size=32)
    if rank == 0:
        torch.save({"history": result.history, "grads": grads}, Path(out) / "ddp.pt")
    torch.distributed.destroy_process_group()


def test_two_process_ddp_matches_single_process(tmp_path):
    from uahl.ml.distributed import DistInfo

    train_ds, _, _ = tiny_windows()
    model_cfg = make_config("informer_star", "compact", **{**TINY, "dropout": 0.0})
    grads = _global_batch_gradients(model_cfg, train_ds.get_batch(torch.arange(64)), DistInfo())
    single = _run(tmp_path / "single", model_kw={**TINY, "dropout": 0.0}, epochs=2, batch_size=32)
    mp.spawn(_ddp_worker, args=(2, _free_port(), str(tmp_path)), nprocs=2, join=True)
    ddp = torch.load(tmp_path / "ddp.pt", weights_only=True)
    # One step: the gradients of 2 × 32 rows with global BatchNorm are the 64-row gradients.
    for name, g in grads.items():
        torch.testing.assert_close(ddp["grads"][name], g, rtol=1e-4, atol=1e-6, msg=name)
    # Whole runs: every epoch's training loss (a mean over all steps) agrees tightly.
    for a, b in zip(single.history, ddp["history"], strict=True):
        assert a["train_loss"] == pytest.approx(b["train_loss"], rel=1e-5)
        # Validation runs in eval mode on BatchNorm running statistics; parameters without
        # gradient in training (e.g. the LayerNorm bias feeding the distilling conv) move
        # by Adam's ±lr on round-off noise and shift those slightly.
        assert a["val_loss"] == pytest.approx(b["val_loss"], rel=1e-2)
