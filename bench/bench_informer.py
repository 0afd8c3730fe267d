"""Speed of Informer* at the paper config (one thread): prediction, training step, FLOPs.

Config: 9 inputs, L = 100, B = 25, F = 5 (31 decoder tokens), d = 512, H = 8,
d_ff = 2048, 2 encoder layers + distilling, 1 decoder layer. Prints medians over
repeats, the FLOP count (torch.utils.flop_counter), the measured fp32 sgemm peak of this
core and the fraction of it reached, ProbSparse against full attention, and — with
``--reference DIR`` pointing at a checkout of the official Informer2020 code (not part of
this repository) — the official model at the same config, timed interleaved with ours so
that the ratios are side by side on the same (shared) machine.

    .venv/bin/python bench/bench_informer.py               # ~3 min
    .venv/bin/python bench/bench_informer.py --reference /path/to/Informer2020 --profile
"""

from __future__ import annotations

import argparse
import functools
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import torch
from torch.utils.flop_counter import FlopCounterMode

from uahl.ml.attention import AttentionLayer
from uahl.ml.informer import Informer, InformerConfig

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the shared tests.helpers
from tests.helpers.attention_reference import unfused_layer_forward  # noqa: E402

L, B, F = 100, 25, 5


def median_time(fn: Callable[[], object], repeats: int, warmup: int = 1) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def interleaved(fns: dict[str, Callable[[], object]], repeats: int) -> dict[str, float]:
    """Median seconds of each function, run in turns so machine load hits all alike."""
    for fn in fns.values():
        fn()
    times: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            t = time.perf_counter()
            fn()
            times[k].append(time.perf_counter() - t)
    return {k: statistics.median(v) for k, v in times.items()}


def sgemm_peak(n: int = 2048, repeats: int = 9) -> float:
    """Best of ``repeats`` (a peak: the least disturbed run on the shared machine)."""
    a, b = torch.randn(n, n), torch.randn(n, n)
    a @ b
    best = min(median_time(lambda: a @ b, 1, warmup=0) for _ in range(repeats))
    return 2 * n**3 / best / 1e9


def batch(n: int, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    x_dec = torch.randn(n, B + F + 1, 9, generator=g)
    x_dec[:, B + 1 :] = 0.0
    return {
        "x_enc": torch.randn(n, L, 9, generator=g),
        "x_dec": x_dec,
        "y": 0.02 * torch.randn(n, F + 1, generator=g),
    }


def flops(fn: Callable[[], object]) -> int:
    counter = FlopCounterMode(display=False)
    with counter:
        fn()
    return counter.get_total_flops()


class Ours:
    def __init__(self, attention: str, *, unfused: bool = False) -> None:
        torch.manual_seed(0)
        self.model = Informer(InformerConfig(attention=attention))
        if unfused:  # same weights (same seed), the layers as before the FLOP cuts
            for module in self.model.modules():
                if isinstance(module, AttentionLayer):
                    module.forward = functools.partial(unfused_layer_forward, module)
        self.opt = torch.optim.Adam(self.model.parameters(), lr=1e-4, foreach=True)

    def predict(self, b: dict[str, torch.Tensor]) -> object:
        self.model.eval()
        with torch.inference_mode():
            return self.model(b)

    def forward_backward(self, b: dict[str, torch.Tensor]) -> None:
        self.model.train()
        self.model.loss(self.model(b), b["y"]).backward()

    def step(self, b: dict[str, torch.Tensor]) -> None:
        self.opt.zero_grad(set_to_none=True)
        self.forward_backward(b)
        self.opt.step()


class Reference:
    """The official Informer2020 model at the same config (label 25 + 1, pred 5)."""

    def __init__(self, path: str) -> None:
        sys.path.insert(0, path)
        from models.model import Informer as OfficialInformer  # type: ignore[import-not-found]

        torch.manual_seed(0)
        kwargs = dict(
            factor=5,
            d_model=512,
            n_heads=8,
            e_layers=2,
            d_layers=1,
            d_ff=2048,
            dropout=0.05,
            attn="prob",
            activation="gelu",
            distil=True,
            mix=True,
        )
        try:
            self.model = OfficialInformer(9, 9, 1, L, B + 1, F, **kwargs)
        except TypeError:  # the released signature also takes embed/freq/device
            self.model = OfficialInformer(
                9, 9, 1, L, B + 1, F, embed="fixed", freq="h", device=torch.device("cpu"), **kwargs
            )
        self.opt = torch.optim.Adam(self.model.parameters(), lr=1e-4, foreach=True)

    @staticmethod
    def args(b: dict[str, torch.Tensor]):
        n = b["x_enc"].shape[0]
        marks = (torch.zeros(n, L, 4), torch.zeros(n, B + F + 1, 4))
        return b["x_enc"], marks[0], b["x_dec"], marks[1]

    def predict(self, b: dict[str, torch.Tensor]) -> object:
        self.model.eval()
        with torch.inference_mode():
            return self.model(*self.args(b))

    def forward_backward(self, b: dict[str, torch.Tensor]) -> None:
        self.model.train()
        out = self.model(*self.args(b))[..., 0]
        ((out - b["y"][:, 1:]) ** 2).mean().backward()

    def step(self, b: dict[str, torch.Tensor]) -> None:
        self.opt.zero_grad(set_to_none=True)
        self.forward_backward(b)
        self.opt.step()


def attention_layer_comparison(repeats: int) -> None:
    torch.manual_seed(0)
    prob = AttentionLayer(512, 8, kind="prob", factor=5, max_len=L).eval()
    full = AttentionLayer(512, 8, kind="full").eval()
    full.load_state_dict(prob.state_dict(), strict=False)
    for n in (1, 128):
        x = torch.randn(n, L, 512)
        with torch.inference_mode():
            t = interleaved(
                {"prob": lambda x=x: prob(x, x), "full": lambda x=x: full(x, x)}, repeats
            )
            diff = float((prob(x, x) - full(x, x)).abs().max())
            scale = float(full(x, x).abs().max())
        print(
            f"  encoder self-attention layer, L={L}, batch {n:3d}: ProbSparse "
            f"{t['prob'] * 1e3:8.2f} ms, full {t['full'] * 1e3:8.2f} ms, prob/full "
            f"{t['prob'] / t['full']:.2f}; max |prob − full| = {diff:.3g} (|full| ≤ {scale:.3g})"
        )


def profile_step(model: Ours, n: int) -> None:
    from torch.profiler import ProfilerActivity, profile

    b = batch(n)
    model.step(b)
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        model.step(b)
    rows = sorted(prof.key_averages(), key=lambda e: e.self_cpu_time_total, reverse=True)
    total = sum(e.self_cpu_time_total for e in rows)
    print(f"  training step at batch {n}, share of self CPU time by op:")
    for e in rows[:14]:
        print(f"    {e.key:42s} {100 * e.self_cpu_time_total / total:5.1f} %  ({e.count} calls)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reference", default=None, help="Informer2020 checkout (optional)")
    parser.add_argument("--repeats", type=int, default=15, help="repeats of the fast timings")
    parser.add_argument("--train-repeats", type=int, default=3, help="repeats at batch 128")
    parser.add_argument("--profile", action="store_true", help="op breakdown of a step")
    parser.add_argument(
        "--unfused", action="store_true", help="also time the layers without the FLOP cuts"
    )
    args = parser.parse_args()
    torch.set_num_threads(1)

    print(f"torch {torch.__version__}, {torch.get_num_threads()} thread")
    peaks = [sgemm_peak()]
    print(f"measured fp32 sgemm peak (2048³, one thread): {peaks[0]:.1f} GFLOP/s")
    peak = peaks[0]

    models: dict[str, Ours | Reference] = {"ours_prob": Ours("prob"), "ours_full": Ours("full")}
    if args.unfused:
        models["ours_unfused"] = Ours("prob", unfused=True)
    if args.reference:
        models["official"] = Reference(args.reference)
    n_params = sum(p.numel() for p in models["ours_prob"].model.parameters())
    print(f"parameters: ours {n_params / 1e6:.3f} M", end="")
    if "official" in models:
        n_ref = sum(p.numel() for p in models["official"].model.parameters() if p.requires_grad)
        print(f", official {n_ref / 1e6:.3f} M", end="")
    print()

    b1, b128 = batch(1), batch(128)
    fl_pred = {k: flops(lambda m=m: m.predict(b1)) for k, m in models.items()}
    fl_train = {k: flops(lambda m=m: m.forward_backward(b128)) for k, m in models.items()}
    for k in models:
        print(
            f"FLOPs {k:10s}: forward {fl_pred[k] / 1e9:.3f} GFLOP per sample, "
            f"forward+backward at batch 128 {fl_train[k] / 1e9:.1f} GFLOP"
        )

    t1 = interleaved({k: (lambda m=m: m.predict(b1)) for k, m in models.items()}, args.repeats)
    tfb1 = interleaved(
        {k: (lambda m=m: m.forward_backward(b1)) for k, m in models.items()}, args.repeats
    )
    peaks.append(sgemm_peak())
    tf128 = interleaved(
        {k: (lambda m=m: m.predict(b128)) for k, m in models.items()}, args.train_repeats
    )
    ts = interleaved({k: (lambda m=m: m.step(b128)) for k, m in models.items()}, args.train_repeats)
    peaks.append(sgemm_peak())
    # The machine is shared: the best sgemm seen is the closest to the true peak.
    peak = max(peaks)
    print(
        f"sgemm peak measured {len(peaks)}× during the run: "
        + ", ".join(f"{p:.1f}" for p in peaks)
        + f" GFLOP/s; fractions below use the best, {peak:.1f}"
    )
    print(f"\nprediction at batch 1 (eval, inference_mode), median of {args.repeats}:")
    for k, t in t1.items():
        print(
            f"  {k:10s} {t * 1e3:7.2f} ms  ({fl_pred[k] / t / 1e9:5.1f} GFLOP/s = "
            f"{100 * fl_pred[k] / t / 1e9 / peak:4.1f} % of peak; FLOP floor "
            f"{fl_pred[k] / peak / 1e6:.1f} ms)"
        )
    print(f"forward+backward at batch 1 (train mode), median of {args.repeats}:")
    for k, t in tfb1.items():
        print(f"  {k:10s} {t * 1e3:7.2f} ms")

    print(f"forward at batch 128 (eval, inference_mode), median of {args.train_repeats}:")
    for k, t in tf128.items():
        print(
            f"  {k:10s} {t:7.3f} s  ({128 * fl_pred[k] / t / 1e9:5.1f} GFLOP/s = "
            f"{100 * 128 * fl_pred[k] / t / 1e9 / peak:4.1f} % of peak)"
        )
    print(f"training step at batch 128 (forward+backward+Adam), median of {args.train_repeats}:")
    for k, t in ts.items():
        print(
            f"  {k:10s} {t:7.3f} s  ({fl_train[k] / t / 1e9:5.1f} GFLOP/s = "
            f"{100 * fl_train[k] / t / 1e9 / peak:4.1f} % of peak; FLOP floor "
            f"{fl_train[k] / peak / 1e9:.2f} s)"
        )
    if "official" in models:
        print("\nratios ours / official (same machine, interleaved):")
        for k in (k for k in models if k != "official"):
            print(
                f"  {k}: prediction b1 {t1[k] / t1['official']:.3f}, forward b128 "
                f"{tf128[k] / tf128['official']:.3f}, training step b128 "
                f"{ts[k] / ts['official']:.3f}"
            )
        print(
            "  issue targets as ratios of the official anchor: prediction 12/22.1 = 0.543, "
            "training step 5.0/7.97 = 0.627"
        )

    print("\nProbSparse vs full attention:")
    attention_layer_comparison(args.repeats)
    with torch.inference_mode():
        a = models["ours_prob"].predict(b128)
        models["ours_full"].model.load_state_dict(
            models["ours_prob"].model.state_dict(), strict=False
        )
        c = models["ours_full"].predict(b128)
    print(
        f"  whole model, same weights: max |μ_prob − μ_full| = "
        f"{float((a['mu'] - c['mu']).abs().max()):.3g} (normalised units): the outputs differ "
        f"(u = 25 < L = 100), so ProbSparse stays the default; full attention is an option."
    )
    if args.profile:
        print()
        profile_step(models["ours_prob"], 32)


if __name__ == "__main__":
    main()
