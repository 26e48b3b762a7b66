"""The whole chain on the built-in synthetic benchmark, in one call.

synthesise an ObMan-layout dataset -> build the SDF training samples of its train split (the
main job) -> export the test split's ground truth -> reconstruct the test split with the
bundled gSDF weights -> score the reconstructions -> write the report page.

Each stage is the library function behind the corresponding command, with that command's
defaults, so the demo is also a recipe: docs/demo.md lists the equivalent command lines.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Callable

from hoprep.errors import HoprepError

# The bundled weights were trained on synthetic data of another seed (hogsdf/weights/
# README.md), so the demo's test split is unseen by the model.
DEMO_SEED = 7


def _stage(log: dict[str, float], name: str, fn: Callable[[], Any]) -> Any:
    t0 = time.perf_counter()
    print(f"[demo] {name} ...", flush=True)
    result = fn()
    log[name] = round(time.perf_counter() - t0, 2)
    return result


def run_demo(out: str | Path, num: int = 40, seed: int = DEMO_SEED, workers: int = 1,
             weights: str = "bundled", mano_root: str | Path | None = None,
             progress: bool = True) -> dict[str, Any]:
    """Run the chain into ``out`` and return a summary of what was written.

    Parameters
    ----------
    out : path
        Output directory: ``data/`` (synthetic dataset), ``samples/`` (build-sdf-samples
        output of the train split), ``gt/`` (test ground truth), ``pred/`` (reconstructions),
        ``pred/eval/`` (scores and ``report.html``).
    num : int
        Synthetic hand-object pairs in all (70/10/20 % train/val/test).
    seed : int
        Seed of the synthetic data and of the sampling.
    workers : int
        Processes for synthesis and sample building.
    weights : str
        ``"bundled"`` or a path to gSDF weights.
    mano_root : path or None
        Real MANO directory; None uses the license-free stand-in.
    """
    try:
        from hogsdf.reconstruct import predict
    except ImportError as exc:  # torch is the optional [model] extra
        raise HoprepError("the demo reconstructs with the bundled gSDF model, which needs PyTorch: "
                          "pip install torch==2.13.0 && pip install -e '.[model]'") from exc
    from hoeval.report import build_report
    from hoeval.score import format_table, score
    from hoprep.datasets import open_dataset
    from hoprep.datasets.export import export_ground_truth
    from hoprep.pipeline.build import build_sdf_samples
    from hoprep.synth.obman import generate

    out = Path(out)
    data, samples, gt, pred = out / "data", out / "samples", out / "gt", out / "pred"
    times: dict[str, float] = {}
    _stage(times, "synthesise", lambda: generate(data, num=num, seed=seed, workers=workers,
                                                 mano_root=mano_root, preview=True, progress=progress))
    build = _stage(times, "build-sdf-samples (train)", lambda: build_sdf_samples(
        "obman", data, "train", samples, workers=workers, seed=seed, mano_root=mano_root,
        progress=progress))
    test = open_dataset("obman", data, "test", mano_root=mano_root)
    _stage(times, "export-gt (test)", lambda: export_ground_truth(test, gt, progress=progress))
    failures = _stage(times, "gsdf predict (test)", lambda: predict(
        weights, gt, pred, split="test", mano_root=mano_root, images=data, progress=progress))
    result = _stage(times, "score", lambda: score(pred, gt, pred / "eval", progress=progress))
    _stage(times, "report", lambda: build_report(pred / "eval", published="obman", progress=progress))
    print(format_table(result.summary))
    return {"out": str(out), "build_counts": build.get("counts"), "predict_failures": failures,
            "report": str(pred / "eval" / "report.html"), "preview": str(data / "preview.png"),
            "stage_seconds": times}
