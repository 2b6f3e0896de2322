"""The training engine on a tiny model: resume, refusals, checkpoint format; one chamfer distance."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree

from clutter_shape.errors import ClutterShapeError
from clutter_shape.evaluation.chamfer import chamfer_distance as evaluation_chamfer
from clutter_shape.geometry.chamfer import chamfer_distance, chamfer_torch
from clutter_shape.training import CHECKPOINT_FORMAT, Batch, Epochs, Once, Run, checkpoint_path, fit
from clutter_shape.training.compiled import for_training
from clutter_shape.training.prefetch import prefetched


@dataclass
class TinyTrain:
    epochs: int = 3
    seed: int = 4
    device: str = "cpu"
    learning_rate: float = 0.05


class TinyHooks:
    """Linear regression with noise drawn from the epoch's streams; ``stop_at`` (epoch, step)
    raises KeyboardInterrupt there, as a killed run."""

    def __init__(self, stop_at: tuple[int, int] | None = None):
        data = np.random.default_rng(0)
        self.x = torch.from_numpy(data.normal(size=(40, 3)).astype(np.float32))
        self.y = self.x @ torch.tensor([1.0, -2.0, 0.5]) + 0.3
        self.stop_at, self.step = stop_at, 0
        self.offset = 0.0

    def examples(self) -> int:
        return len(self.x)

    def build(self) -> torch.nn.Module:
        return torch.nn.Sequential(torch.nn.Linear(3, 8), torch.nn.Dropout(0.1), torch.nn.Linear(8, 1))

    def loss(self, network: torch.nn.Module, batch: Batch) -> tuple[torch.Tensor, dict[str, float]]:
        if self.stop_at == (batch.epoch, self.step):
            raise KeyboardInterrupt
        self.step += 1
        x = self.x[batch.indices] + torch.from_numpy(batch.rng.normal(0, 0.01, (len(batch.indices), 3))).float()
        x = x + 0.01 * torch.randn(x.shape, generator=batch.generator)
        loss = (network(x).squeeze(1) + self.offset - self.y[batch.indices]).square().mean()
        return loss, {"mse": float(loss.detach())}

    def validate(self, network: torch.nn.Module) -> dict[str, float]:
        return {"val_mse": float((network(self.x).squeeze(1) - self.y).square().mean())}

    def summary(self, record: dict) -> str:
        return f"mse {record['mse']:.3f} | val {record.get('val_mse', float('nan')):.3f}"


def _fit(
    out: Path,
    hooks: TinyHooks,
    train: TinyTrain | None = None,
    calls: list | None = None,
    prepare_settings=None,
    validate_every: int = 1,
):
    train = train or TinyTrain()
    run = Run(out.parent, out, train, [out.parent], [], progress=False, settings={"train": vars(train).copy()})

    def prepare(result) -> dict:
        (calls if calls is not None else []).append("prepare")
        return {"offset": 0.25, "weights": torch.arange(3.0)}

    def restore(state: dict) -> None:
        hooks.offset = float(state["offset"])
        assert torch.equal(state["weights"], torch.arange(3.0))

    def keep_offset(result) -> dict:
        hooks.offset = float(result.results["prepare"]["offset"])
        return {}

    stages = [
        Once("prepare", prepare, restore, settings=prepare_settings),
        Once("set offset", keep_offset),
        Epochs("net", hooks, train.epochs, 8, train.learning_rate, 1e-4, validate_every),
    ]
    return fit(run, stages)


def test_resume_after_an_interrupted_epoch_gives_the_same_weights(tmp_path):
    whole = _fit(tmp_path / "a.pt", TinyHooks())
    assert [h["epoch"] for h in whole.trained["net"].history] == [1, 2, 3]
    calls = []
    with pytest.raises(KeyboardInterrupt):
        _fit(tmp_path / "b.pt", TinyHooks(stop_at=(1, 7)), calls=calls)  # in the middle of epoch 2
    saved = torch.load(checkpoint_path(tmp_path / "b.pt"), weights_only=True)  # tensors and plain values only
    assert saved["format"] == CHECKPOINT_FORMAT and saved["stages"]["net"]["epoch"] == 1
    resumed = _fit(tmp_path / "b.pt", TinyHooks(), calls=calls)
    assert calls == ["prepare"]  # the kept one-shot stage is restored, not redone
    assert resumed.trained["net"].resumed_after_epoch == 1
    assert resumed.trained["net"].history == whole.trained["net"].history
    for (name, a), (_, b) in zip(
        whole.trained["net"].network.state_dict().items(),
        resumed.trained["net"].network.state_dict().items(),
        strict=True,
    ):
        assert torch.equal(a, b), name
    record = resumed.record("net", note=1)
    assert record["history"] == whole.trained["net"].history and record["note"] == 1
    assert record["resumed_after_epoch"] == 1 and record["seconds"] > saved["seconds"] > 0
    again = _fit(tmp_path / "b.pt", TinyHooks(stop_at=(0, 0)))  # all done: no step is taken
    assert again.trained["net"].history == whole.trained["net"].history
    assert again.trained["net"].metrics == {"val_mse": whole.trained["net"].history[-1]["val_mse"]}


@pytest.mark.parametrize("every, validated", [(2, [2, 4, 5]), (0, [5])])
def test_validation_every_few_epochs_and_after_the_last_trains_the_same(tmp_path, every, validated):
    whole = _fit(tmp_path / "a.pt", TinyHooks(), TinyTrain(epochs=5))
    sparse = _fit(tmp_path / "b.pt", TinyHooks(), TinyTrain(epochs=5), validate_every=every)
    history = sparse.trained["net"].history
    assert [h["epoch"] for h in history if "val_mse" in h] == validated
    assert all("mse" in h for h in history)
    assert sparse.trained["net"].metrics == {"val_mse": whole.trained["net"].history[-1]["val_mse"]}
    for a, b in zip(whole.trained["net"].network.parameters(), sparse.trained["net"].network.parameters(), strict=True):
        assert torch.equal(a, b)


def test_prefetched_batches_come_in_order_with_the_same_draws():
    def draws() -> np.random.Generator:
        return np.random.default_rng(7)

    rng = draws()
    ahead = list(prefetched(lambda n: rng.normal(size=n), range(1, 30)))
    rng = draws()
    assert all(np.array_equal(a, rng.normal(size=n)) for n, a in zip(range(1, 30), ahead, strict=True))
    assert list(prefetched(lambda n: n, [])) == []

    def fails_at_three(n: int) -> int:
        if n == 3:
            raise ValueError("three")
        return n

    seen = []
    with pytest.raises(ValueError, match="three"):
        seen.extend(prefetched(fails_at_three, range(6)))
    assert seen == [0, 1, 2]


def test_a_kept_stage_with_changed_settings_runs_again_and_later_stages_are_kept(tmp_path):
    calls = []
    first = _fit(tmp_path / "a.pt", TinyHooks(), calls=calls, prepare_settings={"range": (0.8, 1.25)})
    _fit(tmp_path / "a.pt", TinyHooks(stop_at=(0, 0)), calls=calls, prepare_settings={"range": (0.8, 1.25)})
    assert calls == ["prepare"]  # same settings (a tuple, saved as a list): restored
    again = _fit(tmp_path / "a.pt", TinyHooks(stop_at=(0, 0)), calls=calls, prepare_settings={"range": (0.7, 1.4)})
    assert calls == ["prepare", "prepare"]  # changed: rerun, while the trained epochs are kept
    assert again.trained["net"].history == first.trained["net"].history
    saved = torch.load(checkpoint_path(tmp_path / "a.pt"), weights_only=True)
    assert saved["stages"]["prepare"]["settings"] == {"range": [0.7, 1.4]}


def test_a_checkpoint_of_other_settings_is_refused(tmp_path):
    _fit(tmp_path / "a.pt", TinyHooks(), TinyTrain(epochs=1))
    with pytest.raises(ClutterShapeError, match="other settings") as error:
        _fit(tmp_path / "a.pt", TinyHooks(), TinyTrain(epochs=1, learning_rate=0.01))
    assert len(str(error.value).splitlines()) == 1


@pytest.mark.parametrize("damage", ["truncate", "garbage", "not a checkpoint", "wrong contents"])
def test_a_damaged_checkpoint_is_refused(tmp_path, damage):
    out = tmp_path / "a.pt"
    _fit(out, TinyHooks(), TinyTrain(epochs=1))
    path = checkpoint_path(out)
    if damage == "truncate":
        path.write_bytes(path.read_bytes()[:300])
    elif damage == "garbage":
        path.write_bytes(b"\x00not torch at all")
    elif damage == "not a checkpoint":
        torch.save({"network": {}}, path)
    else:
        state = torch.load(path, weights_only=True)
        state["stages"]["net"]["network"] = {"bogus": torch.zeros(2)}
        torch.save(state, path)
    with pytest.raises(ClutterShapeError, match="delete it to start afresh") as error:
        _fit(out, TinyHooks(), TinyTrain(epochs=1))
    assert len(str(error.value).splitlines()) == 1


def test_the_two_chamfer_paths_agree():
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(300, 3)), rng.normal(size=(200, 3)) + 0.2
    by_trees = chamfer_distance(a, b)
    batched = chamfer_torch(torch.from_numpy(np.stack([a, a])), torch.from_numpy(np.stack([b, b])))
    assert batched.shape == (2,) and batched.numpy() == pytest.approx([by_trees] * 2, rel=1e-9)
    assert float(chamfer_torch(torch.from_numpy(a), torch.from_numpy(b))) == pytest.approx(by_trees, rel=1e-9)
    assert evaluation_chamfer is chamfer_distance
    # Differentiable; the strided estimate with prebuilt trees is exact when it keeps every point.
    points = torch.from_numpy(a).requires_grad_()
    chamfer_torch(points, torch.from_numpy(b)).backward()
    assert points.grad is not None and torch.isfinite(points.grad).all()
    assert chamfer_distance(a, b, cKDTree(a), cKDTree(b), samples=1000, workers=1) == pytest.approx(by_trees)
    ab, ba = cKDTree(b).query(a[::6])[0], cKDTree(a).query(b[::4])[0]  # strides 300 // 50 and 200 // 50
    assert chamfer_distance(a, b, samples=50) == pytest.approx(np.mean(ab**2) + np.mean(ba**2))


class SmallPointHooks:
    """The point network (narrow) on one random cloud: cross-entropy of its categories."""

    def __init__(self):
        from clutter_shape.segmentation.config import PointNetConfig
        from clutter_shape.segmentation.hierarchy import build_hierarchy
        from clutter_shape.segmentation.pointnet import hierarchy_tensors

        rng = np.random.default_rng(3)
        points = rng.uniform(-0.1, 0.1, (600, 3)).astype(np.float32)
        self.config = PointNetConfig(channels=(8, 16, 16, 16))
        self.levels = hierarchy_tensors(build_hierarchy(points, self.config.voxel_sizes, self.config.neighbours), "cpu")
        colours = rng.uniform(-0.5, 0.5, (600, 3))
        self.features = torch.from_numpy(np.concatenate([points / 0.3, colours], 1).astype(np.float32))
        self.target = torch.from_numpy(rng.integers(0, 4, 600))

    def examples(self) -> int:
        return 4

    def build(self) -> torch.nn.Module:
        from clutter_shape.segmentation.pointnet import PointSegNet

        return PointSegNet(self.config, 4)

    def loss(self, network: torch.nn.Module, batch: Batch) -> tuple[torch.Tensor, dict[str, float]]:
        loss = torch.nn.functional.cross_entropy(network(self.features, self.levels)["semantic"], self.target)
        return loss, {"ce": float(loss.detach())}

    def validate(self, network: torch.nn.Module) -> dict[str, float]:
        return self.loss(network, None)[1]

    def summary(self, record: dict) -> str:
        return f"ce {record['ce']:.3f}"


def test_deterministic_mode_skips_the_nan_fill_and_trains_the_same_point_network():
    """Training runs without torch's NaN fill of new tensors (about 12% of a point step); the
    parameters after a few steps are the same bit for bit, and the settings come back."""
    from clutter_shape.training.engine import deterministic

    hooks = SmallPointHooks()

    def trained(fill: bool) -> torch.Tensor:
        torch.manual_seed(0)
        network = hooks.build().train()
        optimizer = torch.optim.AdamW(network.parameters(), 1e-2)
        with deterministic():
            assert torch.are_deterministic_algorithms_enabled()
            assert not torch.utils.deterministic.fill_uninitialized_memory
            torch.utils.deterministic.fill_uninitialized_memory = fill
            for _ in range(3):
                loss = hooks.loss(network, None)[0]
                optimizer.zero_grad()
                loss.backward()
                optimizer.step()
        return torch.cat([p.detach().flatten() for p in network.parameters()])

    before = (torch.are_deterministic_algorithms_enabled(), torch.utils.deterministic.fill_uninitialized_memory)
    assert torch.equal(trained(True), trained(False))
    after = (torch.are_deterministic_algorithms_enabled(), torch.utils.deterministic.fill_uninitialized_memory)
    assert after == before


def test_compiled_training_steps_give_the_eager_network_to_rounding(tmp_path):
    """``Epochs(compile=True)`` trains through torch.compile: the same parameters as eager
    steps to rounding, the same bit for bit when run again; the record, the checkpoint and a
    resumed finished run say it was compiled."""
    from clutter_shape.training.compiled import compile_problem

    if compile_problem("cpu") is not None:  # a machine without a C++ compiler trains eagerly
        pytest.skip(f"torch.compile does not work here: {compile_problem('cpu')}")

    def trained(name: str, compile: bool):
        train = TinyTrain(epochs=2, learning_rate=1e-2)
        out = tmp_path / name
        run = Run(out.parent, out, train, [out.parent], [], progress=False, settings={"train": vars(train).copy()})
        stage = Epochs("net", SmallPointHooks(), train.epochs, 2, train.learning_rate, 1e-4, compile=compile)
        return run, stage, fit(run, [stage])

    flat = lambda result: torch.cat([p.detach().flatten() for p in result.trained["net"].network.parameters()])  # noqa: E731
    _, _, eager = trained("eager.pt", False)
    run, stage, compiled = trained("compiled.pt", True)
    _, _, again = trained("again.pt", True)
    assert not eager.trained["net"].compiled and compiled.trained["net"].compiled
    # The same computation to rounding: the same losses, and the same gradients (the
    # parameters after a few AdamW steps are no test: Adam moves a parameter whose gradient
    # is nearly zero by a whole step either way, by the sign of that rounding).
    losses = lambda result: [h["ce"] for h in result.trained["net"].history]  # noqa: E731
    assert losses(compiled) == pytest.approx(losses(eager), rel=1e-5)
    hooks = SmallPointHooks()
    torch.manual_seed(0)
    network = hooks.build().train()
    stepping, was_compiled = for_training(network, True, "cpu", print)
    gradients = []
    for module in (network, stepping):
        network.zero_grad()
        hooks.loss(module, None)[0].backward()
        # (compiled, the heads the loss leaves out get zero gradients instead of none)
        grads = [torch.zeros_like(p) if p.grad is None else p.grad for p in network.parameters()]
        gradients.append(torch.cat([g.flatten() for g in grads]))
    assert was_compiled
    assert torch.allclose(*gradients, rtol=1e-3, atol=1e-4 * float(gradients[0].abs().max()))
    assert torch.equal(flat(compiled), flat(again))
    assert compiled.record("net")["compiled"] and not eager.record("net")["compiled"]
    saved = torch.load(checkpoint_path(tmp_path / "compiled.pt"), weights_only=True)
    assert saved["stages"]["net"]["compiled"] is True
    resumed = fit(run, [stage])  # nothing left to train
    assert resumed.trained["net"].compiled and torch.equal(flat(resumed), flat(compiled))


def test_without_a_working_compiler_the_steps_run_eagerly():
    """Where Inductor finds no C++ compiler, the probe says why and ``for_training`` keeps
    the eager network, with one line saying so."""
    import torch._inductor.config as inductor

    from clutter_shape.training.compiled import compile_problem

    said: list[str] = []
    network = torch.nn.Linear(3, 2)
    compile_problem.cache_clear()
    torch._dynamo.reset()  # forget the probe compiled by an earlier test
    no_compiler = {"cpp.cxx": ("/nonexistent/c++",), "fx_graph_cache": False}
    with inductor.patch(no_compiler):  # torch's own config patch
        stepping, compiled = for_training(network, True, "cpu", said.append)
    compile_problem.cache_clear()  # the next probe sees the real compiler again
    torch._dynamo.reset()
    assert stepping is network and not compiled
    assert len(said) == 1 and "training eagerly" in said[0] and "InductorError" in said[0]
    assert for_training(network, False, "cpu", said.append) == (network, False) and len(said) == 1
