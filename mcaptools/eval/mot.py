"""Multi-object tracking metrics: CLEAR MOT (MOTA), identity (IDF1) and HOTA, from the definitions.

Input: one `TrackFrame` per image, in time order: the truth boxes (track_id > 0, one box per
id and frame), the tracker's boxes (track_id > 0, likewise) and optionally which truth boxes
are distractors (`ignore`). Similarity is the IoU of the boxes.

* **Distractors** (MOTChallenge preprocessing, as the official devkit and TrackEval do): per
  frame, the tracks are matched one-to-one to all truth boxes, distractors included, by
  maximum total IoU among pairs with IoU >= `MotConfig.iou_threshold`; a track matched to a
  distractor is removed, and the distractors themselves are removed, before any metric is
  computed. A track on a distractor is thus neither a true nor a false positive, and a
  missed distractor is not a miss (what `mcaptools.eval.matching` does for detections).
* **CLEAR MOT** (Bernardin and Stiefelhagen 2008, TrackEval's variant): per frame a
  one-to-one assignment of truth to tracks among pairs with IoU >= threshold that keeps the
  previous frame's pairs where it can (they get a bonus larger than any IoU sum) and
  otherwise maximises the IoU sum. An ID switch is a truth id matched to a track id other
  than the one it was last matched to (in any earlier frame); a fragmentation is a truth
  trajectory that resumes being tracked after an interruption.
  MOTA = 1 - (FN + FP + IDSW) / truths, MOTP = mean IoU of the matches. A frame with no
  tracks interrupts every trajectory here; TrackEval skips such a frame without clearing
  its previous-frame pairs, so its Frag (and, in rare ties, IDSW) can differ there.
* **Identity** (Ristani et al. 2016): one global bipartite matching of truth trajectories
  to track trajectories maximising IDTP, the number of frames in which a matched pair's
  boxes overlap by IoU >= threshold (Hungarian assignment); IDFN = truth boxes - IDTP,
  IDFP = track boxes - IDTP, IDF1 = 2 IDTP / (2 IDTP + IDFP + IDFN), IDP and IDR.
* **HOTA** (Luiten et al. 2020), for each alpha in 0.05, 0.10, ..., 0.95: per frame a
  one-to-one assignment maximising IoU weighted by the pair's global alignment score
  (the pair's summed IoU-share over its trajectories' union), a match kept if IoU >= alpha;
  DetA = TP / (TP + FN + FP); for every TP the association IoU of its pair,
  A(c) = TPA / (TPA + FNA + FPA) = matches of the pair / (truth length + track length -
  matches), AssA = mean of A(c) over the TPs; HOTA_alpha = sqrt(DetA * AssA); LocA the mean
  IoU of the TPs. The reported HOTA, DetA and AssA are the means over the 19 alphas; LocA
  the mean over the alphas that have a TP (TrackEval counts an alpha without TPs as LocA 1,
  which makes a tracker with IoU 0.6 everywhere score LocA 0.75; here it scores 0.6).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment  # type: ignore[import-untyped]

from mcaptools.boxes import iou_matrix
from mcaptools.errors import UsageError
from mcaptools.eval.matching import IOU_THRESHOLD
from mcaptools.types import BoolArray, Boxes, FloatArray, IntArray

"""Match threshold of CLEAR MOT, identity and distractor removal (MOTChallenge's)."""
HOTA_ALPHA_STEPS = 19
"""HOTA localisation thresholds: alpha = 0.05 * k for k = 1..19 (0.05 to 0.95)."""
HOTA_ALPHA_STEP = 0.05
CONTINUITY_BONUS = 1000.0
"""Added to the score of a truth-track pair matched in the previous frame: more than any
frame's IoU sum could gain, so CLEAR MOT keeps existing pairs whenever they still overlap."""
EPS = float(np.finfo(np.float64).eps)


@dataclass(frozen=True)
class TrackFrame:
    """One image: `truth` and `tracks` (both with track_id > 0, unique within the frame);
    `ignore[i]` marks truth box i as a distractor (see the module docstring)."""

    truth: Boxes
    tracks: Boxes
    ignore: BoolArray | None = None


@dataclass(frozen=True)
class MotConfig:
    iou_threshold: float = IOU_THRESHOLD
    """IoU a truth-track pair needs to match in CLEAR MOT, identity and distractor removal."""


@dataclass(frozen=True)
class ClearMot:
    """CLEAR MOT counts. `truths` = TP + FN, the number of (non-distractor) truth boxes."""

    tp: int
    fp: int
    fn: int
    id_switches: int
    fragmentations: int
    iou_sum: float
    mostly_tracked: int
    mostly_lost: int
    truth_ids: int

    @property
    def truths(self) -> int:
        return self.tp + self.fn

    @property
    def mota(self) -> float:
        return 1.0 - (self.fn + self.fp + self.id_switches) / max(1, self.truths)

    @property
    def motp(self) -> float:
        return self.iou_sum / self.tp if self.tp else 0.0


@dataclass(frozen=True)
class Identity:
    """ID-measure counts of Ristani et al. 2016."""

    idtp: int
    idfp: int
    idfn: int

    @property
    def idf1(self) -> float:
        total = 2 * self.idtp + self.idfp + self.idfn
        return 2 * self.idtp / total if total else 0.0

    @property
    def idp(self) -> float:
        return self.idtp / (self.idtp + self.idfp) if self.idtp + self.idfp else 0.0

    @property
    def idr(self) -> float:
        return self.idtp / (self.idtp + self.idfn) if self.idtp + self.idfn else 0.0


@dataclass(frozen=True)
class Hota:
    """HOTA per alpha (arrays of length `HOTA_ALPHA_STEPS`) and their means (properties)."""

    alphas: FloatArray
    tp: IntArray
    fn: IntArray
    fp: IntArray
    assa_per_alpha: FloatArray
    loca_per_alpha: FloatArray

    @property
    def deta_per_alpha(self) -> FloatArray:
        return np.asarray(self.tp / np.maximum(1, self.tp + self.fn + self.fp), np.float64)

    @property
    def hota_per_alpha(self) -> FloatArray:
        return np.asarray(np.sqrt(self.deta_per_alpha * self.assa_per_alpha), np.float64)

    @property
    def hota(self) -> float:
        return float(np.mean(self.hota_per_alpha))

    @property
    def deta(self) -> float:
        return float(np.mean(self.deta_per_alpha))

    @property
    def assa(self) -> float:
        return float(np.mean(self.assa_per_alpha))

    @property
    def loca(self) -> float:
        """Mean IoU of the TPs over the alphas that have TPs (0 if none has)."""
        has = self.tp > 0
        return float(np.mean(self.loca_per_alpha[has])) if has.any() else 0.0


@dataclass(frozen=True)
class MotMetrics:
    """All three families over one sequence (or several, see `evaluate`)."""

    clear: ClearMot
    identity: Identity
    hota: Hota
    frames: int
    removed_on_distractors: int = 0

    def summary(self) -> dict[str, float]:
        """The headline figures, for reports and tables."""
        c, i, h = self.clear, self.identity, self.hota
        return {
            "MOTA": c.mota, "MOTP": c.motp, "IDF1": i.idf1, "IDP": i.idp, "IDR": i.idr,
            "HOTA": h.hota, "DetA": h.deta, "AssA": h.assa, "LocA": h.loca,
            "IDSW": float(c.id_switches), "Frag": float(c.fragmentations), "TP": float(c.tp),
            "FP": float(c.fp), "FN": float(c.fn), "MT": float(c.mostly_tracked),
            "ML": float(c.mostly_lost), "frames": float(self.frames),
        }  # fmt: skip


MOSTLY_TRACKED = 0.8
"""A truth trajectory matched in more than this share of its frames is mostly tracked."""
MOSTLY_LOST = 0.2
"""... and one matched in less than this share mostly lost (CLEAR MOT convention)."""


@dataclass(frozen=True)
class _Sequence:
    """Frames with dense ids: `gt[t]`, `pr[t]` index 0..n-1; `iou[t]` (len gt, len pr)."""

    gt: list[IntArray]
    pr: list[IntArray]
    iou: list[FloatArray]
    n_gt: int
    n_pr: int
    gt_length: FloatArray = field(repr=False)
    pr_length: FloatArray = field(repr=False)


# -- public entry points ------------------------------------------------------------------


def evaluate(frames: Sequence[TrackFrame], config: MotConfig | None = None) -> MotMetrics:
    """MOTA, IDF1 and HOTA of one sequence of frames (time order).

    For several sequences, evaluate each (ids are per sequence) and combine with `combine`.
    """
    config = config or MotConfig()
    kept = [remove_distractors(f, config.iou_threshold) for f in frames]
    removed = sum(len(f.tracks) - len(k.tracks) for f, k in zip(frames, kept, strict=True))
    seq = _prepare(kept)
    return MotMetrics(
        clear=clear_mot(seq, config.iou_threshold),
        identity=identity(seq, config.iou_threshold),
        hota=hota(seq),
        frames=len(frames),
        removed_on_distractors=removed,
    )


def combine(parts: Sequence[MotMetrics]) -> MotMetrics:
    """Several sequences' metrics as one: counts summed, HOTA's association re-weighted by TP
    and LocA by TP (as TrackEval combines sequences)."""
    if not parts:
        raise UsageError("combine: no sequences to combine")
    c = [p.clear for p in parts]
    clear = ClearMot(*(sum(getattr(x, name) for x in c) for name in ClearMot.__dataclass_fields__))
    ids = [p.identity for p in parts]
    ident = Identity(*(sum(getattr(x, n) for x in ids) for n in Identity.__dataclass_fields__))
    tp = np.sum([p.hota.tp for p in parts], axis=0)
    weights = np.maximum(1, tp)

    def weighted(name: str) -> FloatArray:
        total = np.sum([getattr(p.hota, name) * p.hota.tp for p in parts], axis=0)
        return np.asarray(total / weights, np.float64)

    h = Hota(
        alphas=parts[0].hota.alphas,
        tp=tp,
        fn=np.sum([p.hota.fn for p in parts], axis=0),
        fp=np.sum([p.hota.fp for p in parts], axis=0),
        assa_per_alpha=weighted("assa_per_alpha"),
        loca_per_alpha=weighted("loca_per_alpha"),
    )
    return MotMetrics(
        clear, ident, h, sum(p.frames for p in parts), sum(p.removed_on_distractors for p in parts)
    )


def pair_by_stamp(
    truth: Mapping[int, Boxes],
    tracks: Mapping[int, Boxes],
    ignore: Mapping[int, Boxes] | None = None,
) -> list[TrackFrame]:
    """Frames at the truth's stamps (sorted): the tracks of the same stamp (none: no tracks),
    the distractor boxes of the same stamp appended to the truth with `ignore` set."""
    frames = []
    for stamp in sorted(truth):
        t = truth[stamp]
        d = ignore.get(stamp, Boxes.empty()) if ignore is not None else Boxes.empty()
        mask = np.concatenate([np.zeros(len(t), bool), np.ones(len(d), bool)])
        frames.append(TrackFrame(Boxes.concat([t, d]), tracks.get(stamp, Boxes.empty()), mask))
    return frames


def remove_distractors(frame: TrackFrame, iou_threshold: float = IOU_THRESHOLD) -> TrackFrame:
    """The frame without its distractors and the tracks matched to them (module docstring)."""
    if frame.ignore is None:
        return frame
    ignore = np.asarray(frame.ignore, bool)
    if ignore.shape != (len(frame.truth),):
        raise UsageError(
            f"TrackFrame.ignore has shape {ignore.shape}; it needs one flag per truth box "
            f"({len(frame.truth)})"
        )
    keep = np.ones(len(frame.tracks), bool)
    if ignore.any() and len(frame.tracks):
        score = iou_matrix(frame.truth.xyxy, frame.tracks.xyxy)
        score[score < iou_threshold - EPS] = 0.0
        rows, cols = linear_sum_assignment(-score)
        matched = score[rows, cols] > EPS
        keep[cols[matched & ignore[rows]]] = False
    return TrackFrame(frame.truth.take(~ignore), frame.tracks.take(keep), None)


# -- preparation --------------------------------------------------------------------------


def _check_ids(ids: IntArray, what: str, t: int) -> None:
    if np.any(ids <= 0):
        raise UsageError(
            f"frame {t}: {what} boxes need track_id > 0 to be evaluated as tracks "
            f"(got {sorted(set(ids[ids <= 0].tolist()))}); truth without identities "
            "(e.g. KITTI object) can only be evaluated as detections"
        )
    if len(np.unique(ids)) != len(ids):
        raise UsageError(f"frame {t}: {what} track ids repeat within the frame: {ids.tolist()}")


def _prepare(frames: Sequence[TrackFrame]) -> _Sequence:
    for t, f in enumerate(frames):
        _check_ids(f.truth.track_id, "truth", t)
        _check_ids(f.tracks.track_id, "track", t)
    none = np.zeros(0, np.int64)
    gt_ids = np.unique(np.concatenate([none, *(f.truth.track_id for f in frames)]))
    pr_ids = np.unique(np.concatenate([none, *(f.tracks.track_id for f in frames)]))
    gt = [np.searchsorted(gt_ids, f.truth.track_id).astype(np.int64) for f in frames]
    pr = [np.searchsorted(pr_ids, f.tracks.track_id).astype(np.int64) for f in frames]
    iou = [iou_matrix(f.truth.xyxy, f.tracks.xyxy) for f in frames]
    gt_length = np.bincount(np.concatenate([none, *gt]), minlength=len(gt_ids))
    pr_length = np.bincount(np.concatenate([none, *pr]), minlength=len(pr_ids))
    return _Sequence(
        gt, pr, iou, len(gt_ids), len(pr_ids), gt_length.astype(float), pr_length.astype(float)
    )


def _assign(score: FloatArray) -> tuple[IntArray, IntArray]:
    """Rows and columns of the maximum-score one-to-one assignment, pairs with score > 0."""
    if score.size == 0:
        empty = np.zeros(0, np.int64)
        return empty, empty
    rows, cols = linear_sum_assignment(-score)
    kept = score[rows, cols] > EPS
    return rows[kept].astype(np.int64), cols[kept].astype(np.int64)


# -- CLEAR MOT ----------------------------------------------------------------------------


def clear_mot(seq: _Sequence, iou_threshold: float = IOU_THRESHOLD) -> ClearMot:
    """CLEAR MOT counts of a prepared sequence (see the module docstring)."""
    last = np.full(seq.n_gt, -1, np.int64)  # track last matched to each truth id, ever
    previous = np.full(seq.n_gt, -1, np.int64)  # ... in the previous frame only
    matched_frames = np.zeros(seq.n_gt)
    starts = np.zeros(seq.n_gt, np.int64)
    tp = fp = fn = switches = 0
    iou_sum = 0.0
    for gt, pr, iou in zip(seq.gt, seq.pr, seq.iou, strict=True):
        score = CONTINUITY_BONUS * (pr[None, :] == previous[gt][:, None]) + iou
        score[iou < iou_threshold - EPS] = 0.0
        rows, cols = _assign(score)
        g, p = gt[rows], pr[cols]
        switches += int(np.count_nonzero((last[g] >= 0) & (last[g] != p)))
        starts[g] += previous[g] < 0
        last[g] = p
        previous[:] = -1
        previous[g] = p
        matched_frames[g] += 1
        tp += len(rows)
        fn += len(gt) - len(rows)
        fp += len(pr) - len(rows)
        iou_sum += float(iou[rows, cols].sum())
    share = matched_frames[seq.gt_length > 0] / seq.gt_length[seq.gt_length > 0]
    mostly_tracked = int(np.count_nonzero(share > MOSTLY_TRACKED))
    partly = int(np.count_nonzero(share >= MOSTLY_LOST)) - mostly_tracked
    return ClearMot(
        tp=tp, fp=fp, fn=fn, id_switches=switches,
        fragmentations=int(np.sum(np.maximum(starts - 1, 0))), iou_sum=iou_sum,
        mostly_tracked=mostly_tracked, mostly_lost=seq.n_gt - mostly_tracked - partly,
        truth_ids=seq.n_gt,
    )  # fmt: skip


# -- identity -----------------------------------------------------------------------------


def identity(seq: _Sequence, iou_threshold: float = IOU_THRESHOLD) -> Identity:
    """IDTP, IDFP, IDFN of a prepared sequence: one global trajectory matching."""
    overlap = np.zeros((seq.n_gt, seq.n_pr))
    for gt, pr, iou in zip(seq.gt, seq.pr, seq.iou, strict=True):
        rows, cols = np.nonzero(iou >= iou_threshold - EPS)
        np.add.at(overlap, (gt[rows], pr[cols]), 1.0)
    rows, cols = _assign(overlap)
    idtp = round(float(overlap[rows, cols].sum()))
    return Identity(
        idtp=idtp,
        idfp=int(seq.pr_length.sum()) - idtp,
        idfn=int(seq.gt_length.sum()) - idtp,
    )


# -- HOTA ---------------------------------------------------------------------------------


def hota_alphas() -> FloatArray:
    return np.asarray(HOTA_ALPHA_STEP * np.arange(1, HOTA_ALPHA_STEPS + 1), np.float64)


def _alignment(seq: _Sequence) -> FloatArray:
    """Global alignment score of every truth-track pair: their soft matches over the union
    of their trajectories (the pair's IoU share counted per frame, as TrackEval does)."""
    soft = np.zeros((seq.n_gt, seq.n_pr))
    for gt, pr, iou in zip(seq.gt, seq.pr, seq.iou, strict=True):
        if iou.size == 0:
            continue
        denominator = iou.sum(0)[None, :] + iou.sum(1)[:, None] - iou
        share = np.divide(iou, denominator, out=np.zeros_like(iou), where=denominator > EPS)
        soft[np.ix_(gt, pr)] += share
    union = seq.gt_length[:, None] + seq.pr_length[None, :] - soft
    return np.asarray(np.divide(soft, union, out=np.zeros_like(soft), where=union > EPS))


def hota(seq: _Sequence) -> Hota:
    """HOTA of a prepared sequence at every alpha (see the module docstring)."""
    alphas = hota_alphas()
    n = len(alphas)
    tp, fn, fp = (np.zeros(n, np.int64) for _ in range(3))
    iou_sum = np.zeros(n)
    matches = np.zeros((n, seq.n_gt, seq.n_pr))
    alignment = _alignment(seq)
    for gt, pr, iou in zip(seq.gt, seq.pr, seq.iou, strict=True):
        rows, cols = _assign(alignment[np.ix_(gt, pr)] * iou)
        for a, alpha in enumerate(alphas):
            ok = iou[rows, cols] >= alpha - EPS
            r, c = rows[ok], cols[ok]
            tp[a] += len(r)
            fn[a] += len(gt) - len(r)
            fp[a] += len(pr) - len(r)
            iou_sum[a] += float(iou[r, c].sum())
            matches[a, gt[r], pr[c]] += 1
    assa = np.zeros(n)
    for a in range(n):
        union = seq.gt_length[:, None] + seq.pr_length[None, :] - matches[a]
        association = matches[a] / np.maximum(1.0, union)
        assa[a] = float(np.sum(matches[a] * association)) / max(1, int(tp[a]))
    loca = np.divide(iou_sum, tp, out=np.zeros(n), where=tp > 0)
    return Hota(alphas, tp, fn, fp, assa, np.asarray(loca, np.float64))


def metrics_dict(m: MotMetrics) -> dict[str, Any]:
    """`MotMetrics.summary` plus HOTA per alpha, JSON-ready."""
    out: dict[str, Any] = dict(m.summary())
    out["HOTA_per_alpha"] = {
        f"{a:.2f}": float(v) for a, v in zip(m.hota.alphas, m.hota.hota_per_alpha, strict=True)
    }
    return out
