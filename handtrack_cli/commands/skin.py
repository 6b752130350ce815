"""``handtrack train-skin`` and ``handtrack skin-eval``: the Gaussian UV skin model (thesis 3.2.1-3.2.2)."""

from __future__ import annotations

import os
from pathlib import Path

import click

from ..errors import HandtrackError
from ..observe.skin_model import SkinModel, probability_for_radius
from ..observe.skin_sets import open_dataset
from ..observe.skin_train import evaluate, plot_histogram, train
from ._common import build_config, config_option, echo, emit_json, guard_output, progress

MAX_SKIPPED_SHOWN = 20


def _threshold(name: str, probability: float | None, radius: float | None, default: float) -> float:
    """A cumulative probability from ``--NAME-probability`` or ``--NAME-radius`` (eq. 3.11)."""
    if probability is not None and radius is not None:
        raise HandtrackError(f"give --{name}-probability or --{name}-radius, not both")
    if radius is not None:
        if not radius > 0:
            raise HandtrackError(f"--{name}-radius must be > 0, got {radius}")
        return probability_for_radius(radius)
    if probability is not None:
        if not 0 < probability < 1:
            raise HandtrackError(f"--{name}-probability must be in (0, 1), got {probability}")
        return probability
    return default


def threshold_options(f):
    for opt in reversed([
        click.option("--strong-probability", type=float, help="Cumulative probability of the strong ellipse "
                     "(eq. 3.12; default 0.40, r_S = 1.011)."),
        click.option("--strong-radius", type=float, help="Or its Mahalanobis radius r_S."),
        click.option("--weak-probability", type=float, help="Cumulative probability of the weak ellipse "
                     "(default 0.65, r_W = 1.449)."),
        click.option("--weak-radius", type=float, help="Or its Mahalanobis radius r_W."),
    ]):
        f = opt(f)
    return f


def dataset_options(f):
    for opt in reversed([
        click.option("--skin-value", type=click.IntRange(0, 255), default=None,
                     help="Grey level of skin in pairs: masks (255 white, 0 black, else exactly that level)."),
        click.option("--invert-masks", is_flag=True, help="Swap skin and non-skin in every image mask."),
        click.option("--workers", type=click.IntRange(1, 64), default=min(2, os.cpu_count() or 1),
                     show_default=True, help="Worker processes over images."),
    ]):
        f = opt(f)
    return f


def _bar(total, desc, unit):
    return progress(total=total, desc=desc, unit=unit)


def _report_skipped(skipped: list[str]) -> None:
    if not skipped:
        return
    click.echo(f"handtrack: warning: skipped {len(skipped)} item(s):", err=True)
    for line in skipped[:MAX_SKIPPED_SHOWN]:
        click.echo(f"  {line}", err=True)
    if len(skipped) > MAX_SKIPPED_SHOWN:
        click.echo(f"  ... and {len(skipped) - MAX_SKIPPED_SHOWN} more", err=True)


def _fmt(x) -> str:
    return "   n/a" if x is None else f"{x:6.4f}"


def _echo_evaluation(ev: dict) -> None:
    if "holdout" in ev:
        echo("held-out images:")
        _echo_evaluation(ev["holdout"])
        echo("test data sets:")
        _echo_evaluation(ev["test"])
        return
    where = f"{ev['images']} images" if ev["images"] else "no images"
    echo(f"evaluation   {ev.get('split', '')} ({where}, {ev['pixels']} pixels, {ev['skin_pixels']} skin)")
    echo("  decision          TPR     FPR     precision  F1")
    for key in ("strong", "strong_or_weak", "hysteresis"):
        if key in ev:
            r = ev[key]
            echo(f"  {key:16s}  {_fmt(r['true_positive_rate'])}  {_fmt(r['false_positive_rate'])}  "
                 f"{_fmt(r['precision'])}     {_fmt(r['f1'])}")


@click.command("train-skin")
@click.argument("datasets", nargs=-1, required=True)
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="The skin model JSON to write (formats.md 4).")
@click.option("--holdout", type=float, default=0.0, show_default=True,
              help="Fraction of the images (UCI: rows) held out for evaluation (seeded split).")
@click.option("--test", "tests", multiple=True, metavar="DATASET", help="Evaluate on this data set (repeatable).")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True, help="Seed of the --holdout split.")
@click.option("--plot", type=click.Path(dir_okay=False, path_type=Path),
              help="PNG of the UV histogram with the strong and weak ellipses.")
@threshold_options
@dataset_options
@click.option("--json", "as_json", is_flag=True, help="Print the model as JSON.")
@config_option
def train_skin_command(datasets, output, holdout, tests, seed, plot, strong_probability, strong_radius,
                       weak_probability, weak_radius, skin_value, invert_masks, workers, as_json, config_path):
    """Fit the Gaussian skin model (eqs. 3.13-3.14) to every DATASET together.

    DATASET is FORMAT:PATH or a bare PATH (format detected): fsd, ibtd, hgr,
    pratheepan, uci (the B G R label text file), or pairs:IMAGES_DIR,MASKS_DIR.
    """
    cfg = build_config(config_path)
    strong = _threshold("strong", strong_probability, strong_radius, cfg.skin.strong_probability)
    weak = _threshold("weak", weak_probability, weak_radius, cfg.skin.weak_probability)
    if not strong < weak:
        raise HandtrackError(f"the strong threshold (p = {strong:.4f}) must lie inside the weak one "
                             f"(p = {weak:.4f})")
    if not 0 <= holdout < 1:
        raise HandtrackError(f"--holdout must be in [0, 1), got {holdout}")
    if not output.parent.is_dir():
        raise HandtrackError("output folder does not exist", output.parent)
    train_sets = [open_dataset(d, skin_value, invert_masks) for d in datasets]
    test_sets = [open_dataset(d, skin_value, invert_masks) for d in tests]
    inputs = [config_path, *(d.path for d in train_sets + test_sets),
              *{p.parent for d in train_sets + test_sets for pair in d.pairs for p in pair if p is not None}]
    guard_output(output, "skin model", *inputs)
    if plot is not None:  # (matplotlib writes the format of the suffix: only a .png is checked as one)
        guard_output(plot, "png" if plot.suffix.lower() == ".png" else None, output, *inputs)
    for d in [] if as_json else train_sets + test_sets:  # (--json: stdout holds the model alone)
        echo(f"data set     {d.name}:{d.path}  ({d.size} {'rows' if d.is_uci else 'images'}"
             f"{', ' + d.rule.describe() if d.rule else ''})")
    result = train(train_sets, strong, weak, holdout=holdout, test=test_sets or None, seed=seed,
                   workers=workers, progress=_bar)
    model = result.model
    model.save(output)
    _report_skipped(result.skipped)
    if plot is not None:
        plot_histogram(result.histogram, model, plot)
    if as_json:
        emit_json(model.to_dict())
        return
    m, c = model.mean, model.covariance
    echo(f"skin model   {output}")
    echo(f"samples      {model.samples} skin pixels")
    echo(f"mean (U, V)  [{m[0]:.2f}, {m[1]:.2f}]")
    echo(f"covariance   [[{c[0, 0]:.2f}, {c[0, 1]:.2f}], [{c[1, 0]:.2f}, {c[1, 1]:.2f}]]")
    echo(f"thresholds   strong p = {model.strong_probability:.4f} (r = {model.strong_radius:.4f}), "
         f"weak p = {model.weak_probability:.4f} (r = {model.weak_radius:.4f})")
    if model.evaluation:
        _echo_evaluation(model.evaluation)
    if plot is not None:
        echo(f"plot         {plot}")


@click.command("skin-eval")
@click.argument("model", type=click.Path(dir_okay=False, path_type=Path))
@click.argument("datasets", nargs=-1, required=True)
@threshold_options
@dataset_options
@click.option("--json", "as_json", is_flag=True, help="Machine-readable output.")
def skin_eval_command(model, datasets, strong_probability, strong_radius, weak_probability, weak_radius,
                      skin_value, invert_masks, workers, as_json):
    """Per-pixel TPR, FPR, precision and F1 of the skin MODEL on each DATASET (together).

    Decisions: strong, strong or weak, and hysteresis (weak kept only when
    8-connected to strong). Thresholds default to the model's own.
    """
    skin = SkinModel.load(model)
    strong = _threshold("strong", strong_probability, strong_radius, skin.strong_probability)
    weak = _threshold("weak", weak_probability, weak_radius, skin.weak_probability)
    try:
        skin = skin.with_thresholds(strong, weak)
    except ValueError as e:
        raise HandtrackError(str(e)) from None
    sets = [open_dataset(d, skin_value, invert_masks) for d in datasets]
    ev, skipped = evaluate(skin, sets, workers=workers, progress=_bar)
    ev["split"] = "data sets: " + ", ".join(f"{d.name}:{d.path}" for d in sets)
    _report_skipped(skipped)
    if as_json:
        emit_json({"model": str(model), "strong_probability": skin.strong_probability,
                   "weak_probability": skin.weak_probability, "evaluation": ev})
        return
    echo(f"skin model   {model} (strong r = {skin.strong_radius:.4f}, weak r = {skin.weak_radius:.4f})")
    _echo_evaluation(ev)


COMMANDS = [train_skin_command, skin_eval_command]
