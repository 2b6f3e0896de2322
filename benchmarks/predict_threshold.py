"""Table III of a validation split's predictions at several minimum scores: the choice of
``PipelineConfig.min_score`` (the segmenter's instances scored below it are dropped).

    clutter-shape predict data/val --out pred_all/val --min-score 0
    python benchmarks/predict_threshold.py data/val pred_all [--scores 0 0.1 0.2 0.3 0.4 0.5 0.6 0.7]

Dropping an instance changes no other object's pose or shape (each is estimated from its
own points), so the objects of one run at --min-score 0, filtered, are what ``predict``
gives at each threshold. Use validation splits only (docs/predict.md).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from clutter_shape.evaluation.box_pr import evaluate_box_split


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("split", type=Path)
    parser.add_argument("pred", type=Path, help="prediction root of a --min-score 0 run")
    parser.add_argument("--scores", type=float, nargs="+", default=[0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8])
    args = parser.parse_args()
    results = evaluate_box_split(args.split, args.pred, min_scores=tuple(args.scores))
    print(f"{args.split}: Table III (%) at each minimum score")
    print("| min score | mAP | mAR | F1 | AP50 | AR50 | predictions / GT |")
    print("|---|---|---|---|---|---|---|")
    for score, result in results.items():
        r = result.overall
        print(
            f"| {score:g} | {r['mAP']:.2f} | {r['mAR']:.2f} | {r['F1']:.2f} | {r['AP50']:.2f} | {r['AR50']:.2f} "
            f"| {r['predictions']} / {r['ground_truth']} |"
        )


if __name__ == "__main__":
    main()
