"""observe.skin_train."""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from .components import hysteresis
from .skin_model import SKIN_STRONG, SkinModel, uv_index
from .skin_sets import UCI_BLOCK_ROWS, Dataset, SkinDataError
from .skin_sets.base import load_pair, read_uci_block, uci_test_rows


def _confusion(predicted: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """[TP, FP, FN, TN] int64 of two bool arrays."""
    tp = np.count_nonzero(predicted & truth)
    fp = np.count_nonzero(predicted) - tp
    fn = np.count_nonzero(truth) - tp
    return np.array([tp, fp, fn, truth.size - tp - fp - fn], dtype=np.int64)


def _histogram_chunk(task):
    """Worker: the int64 (65536,) UV histogram of the skin pixels of a chunk of items.

    ``task`` = (items, uci_holdout) with items ``(dataset_index, kind, a, b, rule)``;
    returns (histogram, {dataset_index: [images, pixels, skin_pixels]}, skipped list, done count).
    """
    items, holdout = task
    hist = np.zeros(65536, dtype=np.int64)
    per, skipped = {}, []
    for di, kind, a, b, rule in items:
        acc = per.setdefault(di, [0, 0, 0])
        if kind == "uci":
            rgb, skin, pos, bad = read_uci_block(a, b[0], b[1])
            if bad:
                skipped.append(f"{a}: {len(bad)} malformed rows skipped (first: line {bad[0]})")
            if holdout is not None:
                keep = ~uci_test_rows(holdout[0], b[0], b[1], holdout[1])[pos]
                rgb, skin = rgb[keep], skin[keep]
            idx = uv_index(rgb)
            hist += np.bincount(idx[skin], minlength=65536)
            acc[1] += len(skin)
            acc[2] += int(np.count_nonzero(skin))
            continue
        loaded = load_pair(a, b, rule)
        if isinstance(loaded, str):
            skipped.append(loaded)
            continue
        rgb, skin = loaded
        idx = uv_index(rgb)
        hist += np.bincount(idx[skin].ravel(), minlength=65536)
        acc[0] += 1
        acc[1] += skin.size
        acc[2] += int(np.count_nonzero(skin))
    return hist, per, skipped, len(items)


def _evaluate_chunk(task):
    """Worker: confusion counts (3, 4) [strong, strong or weak, hysteresis] x [TP, FP, FN, TN]
    of a chunk of items under ``model``; UCI rows have no neighbours, so no hysteresis."""
    items, model_dict, holdout = task
    model = SkinModel.from_dict(model_dict)
    counts = np.zeros((3, 4), dtype=np.int64)
    skipped, images = [], 0
    for _, kind, a, b, rule in items:
        if kind == "uci":
            rgb, skin, pos, bad = read_uci_block(a, b[0], b[1])
            if bad:
                skipped.append(f"{a}: {len(bad)} malformed rows skipped (first: line {bad[0]})")
            if holdout is not None:
                sel = uci_test_rows(holdout[0], b[0], b[1], holdout[1])[pos]
                rgb, skin = rgb[sel], skin[sel]
            classes = model.classify_index(uv_index(rgb))
        else:
            loaded = load_pair(a, b, rule)
            if isinstance(loaded, str):
                skipped.append(loaded)
                continue
            rgb, skin = loaded
            classes = model.classify(rgb)
            counts[2] += _confusion(hysteresis(classes), skin)
            images += 1
        counts[0] += _confusion(classes == SKIN_STRONG, skin)
        counts[1] += _confusion(classes != 0, skin)
    return counts, skipped, images, len(items)


def _rates(c: np.ndarray) -> dict[str, float | None]:
    tp, fp, fn, tn = (int(x) for x in c)
    div = lambda a, b: None if b == 0 else a / b  # noqa: E731
    tpr, fpr, prec = div(tp, tp + fn), div(fp, fp + tn), div(tp, tp + fp)
    f1 = None if not tpr or not prec else 2 * prec * tpr / (prec + tpr)
    return {"true_positive_rate": tpr, "false_positive_rate": fpr, "precision": prec, "f1": f1,
            "true_positives": tp, "false_positives": fp, "false_negatives": fn, "true_negatives": tn}


def _map(fn, tasks: list, workers: int, progress, total: int, desc: str, unit: str):
    """Run ``fn`` over ``tasks`` (in ``workers`` processes when that pays), yielding results,
    with a progress bar over ``total`` items."""
    bar = progress(total=total, desc=desc, unit=unit) if progress else None
    try:
        if workers > 1 and len(tasks) > 1:
            import multiprocessing

            # spawn: no inherited OpenGL contexts or threads from the parent process.
            with multiprocessing.get_context("spawn").Pool(min(workers, len(tasks))) as pool:
                for result in pool.imap_unordered(fn, tasks):
                    if bar is not None:
                        bar.update(result[-1])
                    yield result
        else:
            for task in tasks:
                result = fn(task)
                if bar is not None:
                    bar.update(result[-1])
                yield result
    finally:
        if bar is not None:
            bar.close()


def _items(datasets: list[Dataset], indices=None):
    """Work items of data sets: one per image, one per block of UCI rows."""
    for di, ds in enumerate(datasets):
        if indices is not None and di not in indices:
            continue
        if ds.is_uci:
            for start in range(0, ds.uci_rows, UCI_BLOCK_ROWS):
                yield di, "uci", ds.path, (start, min(UCI_BLOCK_ROWS, ds.uci_rows - start)), None
        else:
            for image, mask in ds.pairs:
                yield di, "image", image, mask, ds.rule


def _chunks(items: list, workers: int, images_per_chunk: int = 8) -> list:
    """Chunks of ``images_per_chunk`` images (a UCI block alone); one chunk when not parallel."""
    if workers <= 1:
        return [items] if items else []
    out, cur = [], []
    for it in items:
        if it[1] == "uci":
            out.append([it])
            continue
        cur.append(it)
        if len(cur) >= images_per_chunk:
            out.append(cur)
            cur = []
    if cur:
        out.append(cur)
    return out


def model_from_histogram(hist: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Maximum-likelihood mean (2,) and covariance (2, 2) of the colours counted in ``hist``
    (256, 256) or (65536,) int64 [u, v] (eqs. 3.13, 3.14; two-pass over the 65536 bins, so exact
    whatever the number of pixels). Returns (mean, covariance, samples)."""
    h = np.asarray(hist, dtype=np.float64).reshape(256, 256)
    n = int(np.asarray(hist, dtype=np.int64).sum())
    if n < 2:
        raise SkinDataError(f"{'no' if n == 0 else 'only one'} skin pixel in the training data")
    u = np.arange(256.0)[:, None]
    v = np.arange(256.0)[None, :]
    mean = np.array([(h * u).sum(), (h * v).sum()]) / n
    du, dv = u - mean[0], v - mean[1]
    cov = np.array([[(h * du * du).sum(), (h * du * dv).sum()],
                    [(h * du * dv).sum(), (h * dv * dv).sum()]]) / (n - 1)
    return mean, cov, n


@dataclass
class TrainingResult:
    """What :func:`train` produced: the model, the (256, 256) int64 [u, v] histogram of the
    training skin pixels, and the skipped items (one line each: file and reason)."""

    model: SkinModel
    histogram: np.ndarray
    skipped: list[str]


def _split(datasets: list[Dataset], holdout: float, seed: int):
    """(train items, test items, uci holdout) of a seeded by-image split (UCI: by row)."""
    items = list(_items(datasets))
    if holdout <= 0:
        return items, [], None
    image_items = [it for it in items if it[1] != "uci"]
    test_flags = np.random.default_rng(seed).random(len(image_items)) < holdout
    test_ids = {id(it) for it, t in zip(image_items, test_flags) if t}
    train_items = [it for it in items if it[1] == "uci" or id(it) not in test_ids]
    test_items = [it for it in items if it[1] == "uci" or id(it) in test_ids]
    return train_items, test_items, (seed, holdout)


def train(datasets: list[Dataset], strong_probability: float = 0.40, weak_probability: float = 0.65,
          holdout: float = 0.0, test: list[Dataset] | None = None, seed: int = 0, workers: int = 2,
          progress=None) -> TrainingResult:
    """Fit the Gaussian of eqs. 3.13-3.14 to every skin pixel of ``datasets`` together.

    Images are streamed (one at a time per worker) into an exact int64 UV
    histogram. ``holdout`` > 0 keeps that fraction of the images (seeded by
    ``seed``; UCI: of the rows) out of training and evaluates the model on
    them; ``test`` data sets are evaluated instead (or too). ``progress`` is a
    tqdm-like factory ``progress(total=, desc=, unit=)``. Bad items are
    skipped and listed; no skin pixel at all is :class:`SkinDataError`.
    """
    if not 0 <= holdout < 1:
        raise SkinDataError(f"--holdout must be in [0, 1), got {holdout}")
    train_items, test_items, uci_holdout = _split(datasets, holdout, seed)
    hist = np.zeros(65536, dtype=np.int64)
    per = {i: [0, 0, 0] for i in range(len(datasets))}
    skipped: list[str] = []
    tasks = [(c, uci_holdout) for c in _chunks(train_items, workers)]
    total = sum(1 for _ in train_items)
    for h, p, s, _ in _map(_histogram_chunk, tasks, workers, progress, total, "training", "image"):
        hist += h
        for k, v in p.items():
            per[k] = [a + b for a, b in zip(per[k], v)]
        skipped += s
    if hist.sum() == 0:
        raise SkinDataError(f"no skin pixels in {', '.join(str(d.path) for d in datasets)} "
                            f"({len(skipped)} items skipped)")
    mean, cov, n = model_from_histogram(hist)
    records = [{"name": d.name, "path": str(d.path), "images": per[i][0], "pixels": per[i][1],
                "skin_pixels": per[i][2]} | ({"mask_rule": d.rule.describe()} if d.rule else {})
               | ({"rows": per[i][1]} if d.is_uci else {}) for i, d in enumerate(datasets)]
    try:
        model = SkinModel(mean, cov, strong_probability, weak_probability, samples=n, datasets=records)
    except ValueError as e:
        raise SkinDataError(f"the skin pixels give no usable Gaussian ({e})") from None
    evaluation = {}
    if test_items:
        ev, sk = evaluate(model, datasets, workers, progress, items=test_items, uci_holdout=uci_holdout)
        ev["split"] = f"holdout {holdout:g} of the images (UCI: rows), seed {seed}"
        evaluation, skipped = ev, skipped + sk
    if test:
        ev, sk = evaluate(model, test, workers, progress)
        ev["split"] = "test data sets: " + ", ".join(f"{d.name}:{d.path}" for d in test)
        skipped += sk
        evaluation = ev if not evaluation else {"holdout": evaluation, "test": ev,
                                                 "true_positive_rate": ev["true_positive_rate"],
                                                 "false_positive_rate": ev["false_positive_rate"]}
    model = replace(model, evaluation=evaluation)
    return TrainingResult(model, hist.reshape(256, 256), skipped)


def evaluate(model: SkinModel, datasets: list[Dataset], workers: int = 2, progress=None, items=None,
             uci_holdout=None) -> tuple[dict, list[str]]:
    """Per-pixel TPR, FPR, precision and F1 of ``model`` on ``datasets``.

    Three decisions: ``strong`` (r <= r_S), ``strong_or_weak`` (r <= r_W) and
    ``hysteresis`` (weak kept only when 8-connected to strong; images only,
    UCI rows have no neighbours). The headline ``true_positive_rate`` /
    ``false_positive_rate`` are hysteresis's when any image was evaluated,
    else strong_or_weak's. Returns (evaluation dict, skipped lines).
    """
    items = list(_items(datasets)) if items is None else items
    counts = np.zeros((3, 4), dtype=np.int64)
    skipped, images = [], 0
    tasks = [(c, model.to_dict(), uci_holdout) for c in _chunks(items, workers)]
    for c, s, n, _ in _map(_evaluate_chunk, tasks, workers, progress, len(items), "evaluating", "image"):
        counts += c
        skipped += s
        images += n
    ev = {"images": images, "pixels": int(counts[1].sum()), "skin_pixels": int(counts[1][0] + counts[1][2]),
          "strong": _rates(counts[0]), "strong_or_weak": _rates(counts[1])}
    if images:
        ev["hysteresis"] = _rates(counts[2])
    head = ev["hysteresis"] if images else ev["strong_or_weak"]
    ev["true_positive_rate"] = head["true_positive_rate"]
    ev["false_positive_rate"] = head["false_positive_rate"]
    return ev, skipped


def plot_histogram(result_hist: np.ndarray, model: SkinModel, path: str | Path, title: str = "") -> None:
    """PNG of the UV histogram of training skin pixels with the strong and weak ellipses
    (figs. 3.4, 3.5: Gaussian-smoothed counts, log colour scale)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm

    h = cv2.GaussianBlur(np.asarray(result_hist, dtype=np.float64), (0, 0), 2.0)
    fig, ax = plt.subplots(figsize=(6, 5.4), dpi=110)
    shown = np.ma.masked_less_equal(h.T, max(h.max() * 1e-6, 1e-9))
    im = ax.imshow(shown, origin="lower", extent=(-0.5, 255.5, -0.5, 255.5), cmap="viridis",
                   norm=LogNorm() if shown.count() else None)
    fig.colorbar(im, ax=ax, label="skin pixels (smoothed)")
    for radius, prob, colour, name in ((model.strong_radius, model.strong_probability, "tab:blue", "strong"),
                                       (model.weak_radius, model.weak_probability, "tab:red", "weak")):
        e = model.ellipse(radius)
        ax.plot(e[:, 0], e[:, 1], color=colour, lw=1.6, label=f"{name}: p = {prob:.2f}, r = {radius:.3f}")
    ax.plot(*model.mean, "w+", ms=10)
    ax.set_xlabel("U")
    ax.set_ylabel("V")
    ax.set_xlim(0, 255)
    ax.set_ylim(0, 255)
    ax.set_title(title or f"skin UV histogram ({model.samples:,} pixels)")
    ax.legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
