"""Profile fidelity: do a dataset's arrangements follow their profiles? (`apor fidelity DATASET`)

Computed from the files of a dataset folder alone (arrangements, catalog, profiles, scenarios),
as apor.figures.read_figures reads them once for card.compute_stats too, so the exporter
(stats.json key `fidelity`, the card's "Profile fidelity" section and chart), the validator and a
viewer all get the same figures. Pure apart from `fidelity_report`, which reads. stats.json keeps
`stored_json()`: the report without the figures stats.json holds elsewhere (the pooled GT-unplaced
ratio and the raw arrangement count, in `by_variant`) or holds in the report already (a
signature's value, its profile's raw figure; a profile's arrangements in the reduced variant, the
raw ones, as the reduced variant holds the same arrangements; the number of profiles, how many
the report holds); `FidelityReport.from_stats` joins them again.

Figures, per profile and per variant (raw and the reduced one), pooled over its arrangements:

    unplaced_ratio           UNPLACED objects / objects
    unp_ratio_actionable     UNPLACED / actionable objects of the clean scenarios (Table I's unp_ratio)
    low/mid/high_share       placed objects on low / mid / high surfaces / placed objects
    enclosed_share           placed objects on enclosed surfaces / placed objects
    distinct_surfaces        surfaces used per arrangement (mean)
    degenerate               arrangements with every placed object on one surface (>= 5 placed)
                             or every object UNPLACED (and their share: degenerate_share)
    category_purity          mean over surfaces holding >= 2 objects of the majority category's share
    lone_object_share        placed objects alone on their surface / placed objects
    consistency              for an instance in several arrangements of one environment, the share
                             of pairs of arrangements where it is on the same surface (UNPLACED too)
    off_room_unplaced_ratio  objects whose room hints exclude the room: share left UNPLACED
    in_room_unplaced_ratio   objects whose room hints name the room: share left UNPLACED
    spare_unplaced_ratio     objects present twice in an arrangement: share with an instance UNPLACED

A figure without anything to measure is None. Each profile's declared signatures (Profile.signatures)
are judged on its raw figures (the model's behaviour before the controlled abstention); a signature
whose figure is None has `pass` None (not measurable here). Separability: nearest-centroid
classification of raw arrangements into profiles from per-arrangement features (SEPARABILITY_FEATURES,
z-scored on the training fold), leave-one-user-out when every profile has >= 2 users, else
leave-one-arrangement-out; accuracy against chance = 1 / number of profiles.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from apor.dataset import DatasetLayout
from apor.figures import (
    DEGENERATE_MIN_PLACED,
    ArrangementCounts,
    ArrangementTally,
    DatasetFigures,
    ObjectLike,
    ScenarioCounts,
    SurfaceLike,
    Tally,
    fmt,
    ratio,
    read_figures,
    tally_arrangement,
)
from apor.models import Profile, ProfileSignatures, SignatureBound
from apor.paper import PAPER_GLOBAL, PAPER_PROFILES
from apor.schema import RAW

#: per-arrangement features of the separability classifier
SEPARABILITY_FEATURES: tuple[str, ...] = (
    "low_share", "mid_share", "high_share", "enclosed_share", "unplaced_ratio", "distinct_surfaces", "category_purity",
)
#: the overall figures stats.json keeps once, in `by_variant`: Table I's pooled GT-unplaced ratio
#: (by_variant[<reduced>].gt_unplaced_ratio) and the raw arrangements (by_variant.raw.arrangements);
#: and the count of profiles the report holds (stats.json: global.profiles, on a valid dataset)
POOLED_UNPLACED, ARRANGEMENTS, PROFILES = "gt_unplaced_ratio_actionable", "arrangements", "profiles"
#: figures that one arrangement cannot show (they compare arrangements)
ACROSS_ARRANGEMENTS: frozenset[str] = frozenset({"consistency"})


# ------------------------------------------------------------------ one arrangement


def arrangement_figures(
    placements: Iterable[tuple[str, str]],
    room: str,
    surfaces: Mapping[str, SurfaceLike],
    objects: Mapping[str, ObjectLike],
) -> dict[str, float | int | None]:
    """The figures of a single arrangement (consistency is None: it needs several)."""
    return tally_arrangement(placements, room, surfaces, objects).figures()


# ------------------------------------------------------------------ signatures


def bound_text(bound: SignatureBound) -> str:
    """`>= 0.45, above the other profiles' mean`: what the signature asks, for tables."""
    parts = []
    if bound.min is not None and bound.max is not None and bound.min == bound.max:
        parts.append(f"= {bound.min:g}")
    else:
        if bound.min is not None:
            parts.append(f">= {bound.min:g}")
        if bound.max is not None:
            parts.append(f"<= {bound.max:g}")
    if bound.vs_others is not None:
        parts.append(f"{bound.vs_others} the other profiles' mean")
    return ", ".join(parts)


def judge(value: float | None, bound: SignatureBound, others_mean: float | None = None) -> bool | None:
    """Whether `value` meets `bound`; None when there is nothing to judge (no value, or a
    comparison with other profiles that have no value)."""
    if value is None:
        return None
    ok = True
    if bound.min is not None:
        ok &= value >= bound.min - 1e-9
    if bound.max is not None:
        ok &= value <= bound.max + 1e-9
    if bound.vs_others is not None:
        if others_mean is None:
            return None
        ok &= value > others_mean if bound.vs_others == "above" else value < others_mean
    return bool(ok)


@dataclass(frozen=True)
class SignatureResult:
    name: str  # a field of ProfileSignatures
    value: float | None
    passed: bool | None  # None: not measurable in this dataset
    expected: str

    def to_json(self) -> dict:
        return {"name": self.name, "value": self.value, "pass": self.passed, "expected": self.expected}

    @classmethod
    def from_json(cls, data: Mapping) -> SignatureResult:
        return cls(data["name"], data["value"], data["pass"], data["expected"])


def judge_signatures(
    signatures: ProfileSignatures, figures: Mapping[str, float | int | None], others: Sequence[Mapping[str, float | int | None]]
) -> list[SignatureResult]:
    """Every declared signature against the profile's `figures`; `others` are the other
    profiles' figures (for `vs_others`)."""
    results = []
    for name, bound in signatures.declared():
        values = [o[name] for o in others if o.get(name) is not None]
        others_mean = round(sum(values) / len(values), 6) if values else None
        expected = bound_text(bound) + (f" ({others_mean:.2f})" if bound.vs_others and others_mean is not None else "")
        value = figures.get(name)
        results.append(SignatureResult(name, value, judge(value, bound, others_mean), expected))
    return results


# ------------------------------------------------------------------ the report


@dataclass(frozen=True)
class ProfileFidelity:
    profile_id: str
    name: str
    paper_unp_ratio: float | None  # Table I
    by_variant: dict[str, dict[str, float | int | None]]  # variant -> figures
    signatures: list[SignatureResult]

    @property
    def signatures_passed(self) -> int:
        return sum(s.passed is True for s in self.signatures)

    @property
    def signatures_total(self) -> int:
        return len(self.signatures)

    def to_json(self) -> dict:
        return {
            "name": self.name,
            "paper_unp_ratio": self.paper_unp_ratio,
            **{variant: dict(figures) for variant, figures in self.by_variant.items()},  # copies: the report stays as measured
            "signatures": [s.to_json() for s in self.signatures],
            "signatures_passed": self.signatures_passed,
            "signatures_total": self.signatures_total,
        }


@dataclass(frozen=True)
class Separability:
    accuracy: float | None
    chance: float | None
    scheme: str  # leave-one-user-out | leave-one-arrangement-out | none
    arrangements: int
    features: tuple[str, ...] = SEPARABILITY_FEATURES

    def to_json(self) -> dict:
        return {
            "accuracy": self.accuracy,
            "chance": self.chance,
            "scheme": self.scheme,
            "variant": RAW,
            "arrangements": self.arrangements,
            "features": list(self.features),
        }


@dataclass(frozen=True)
class FidelityReport:
    """What `fidelity_report` measures; `to_json` is the stats.json contract:

    {"profiles": {id: {"name", "paper_unp_ratio", "raw": {...}, "<reduced>": {...},
                       "signatures": [{"name", "value", "pass", "expected"}],
                       "signatures_passed", "signatures_total"}},
     "separability": {"accuracy", "chance", "scheme", "variant", "arrangements", "features"},
     "overall": {...}, "variants": [reduced, raw]}
    """

    variants: tuple[str, str]  # (reduced, raw)
    profiles: dict[str, ProfileFidelity]
    separability: Separability
    overall: dict[str, float | int | None] = field(default_factory=dict)

    @property
    def reduced_variant(self) -> str:
        return self.variants[0]

    def to_json(self) -> dict:
        return {
            "variants": list(self.variants),
            "profiles": {pid: p.to_json() for pid, p in self.profiles.items()},
            "separability": self.separability.to_json(),
            "overall": dict(self.overall),
        }

    def stored_json(self) -> dict:
        """What stats.json keeps under `fidelity` (one copy of each figure): `to_json` without the
        pooled GT-unplaced ratio and the raw arrangement count (`overall` and `separability`),
        which `by_variant` holds; without `overall.profiles`, the number of `profiles` (which
        global.profiles, profiles.parquet's rows, equals on a valid dataset: unique ids, and every
        arrangement's profile among them); without a profile's `arrangements` in the reduced
        variant, its raw ones (the validator requires both variants to hold the same
        arrangements); and without each signature's value, its profile's raw figure of that name.
        `from_stats` joins them again."""
        data = self.to_json()
        del data["overall"][POOLED_UNPLACED], data["overall"][ARRANGEMENTS], data["separability"][ARRANGEMENTS]
        del data["overall"][PROFILES]
        for p in data["profiles"].values():
            p[self.reduced_variant] = {k: v for k, v in p[self.reduced_variant].items() if k != ARRANGEMENTS}
            p["signatures"] = [{k: v for k, v in s.items() if k != "value"} for s in p["signatures"]]
        return data

    @classmethod
    def from_stats(cls, stats: Mapping) -> FidelityReport:
        """The whole report from a stats.json: its `fidelity`, the pooled GT-unplaced ratio of the
        evaluation variant and the raw arrangements from `by_variant`, each profile's reduced
        arrangements and each signature's value from its raw figures, the number of profiles from
        `fidelity.profiles`. A `fidelity` or `by_variant` of another shape (hand-edited, another
        layout) raises LookupError, TypeError, ValueError or AttributeError, which a reader that
        must go on (the viewer) catches."""
        stored, by_variant = stats["fidelity"], stats["by_variant"]
        reduced = stored["variants"][0]
        arrangements = by_variant[RAW][ARRANGEMENTS]
        return cls.from_json({
            **stored,
            "profiles": {
                pid: {
                    **p,
                    reduced: {ARRANGEMENTS: p[RAW][ARRANGEMENTS], **p[reduced]},
                    "signatures": [{**s, "value": p[RAW].get(s["name"])} for s in p["signatures"]],
                }
                for pid, p in stored["profiles"].items()
            },
            "separability": {**stored["separability"], ARRANGEMENTS: arrangements},
            "overall": {
                **stored["overall"],
                POOLED_UNPLACED: by_variant[reduced]["gt_unplaced_ratio"],
                ARRANGEMENTS: arrangements,
                PROFILES: len(stored["profiles"]),
            },
        })

    @classmethod
    def from_json(cls, data: Mapping) -> FidelityReport:
        """Read back what `to_json` wrote (stats.json's `fidelity`), e.g. to render it again."""
        variants = tuple(data["variants"])
        profiles = {
            pid: ProfileFidelity(
                profile_id=pid,
                name=p["name"],
                paper_unp_ratio=p["paper_unp_ratio"],
                by_variant={v: dict(p[v]) for v in variants},
                signatures=[SignatureResult.from_json(s) for s in p["signatures"]],
            )
            for pid, p in data["profiles"].items()
        }
        s = data["separability"]
        separability = Separability(s["accuracy"], s["chance"], s["scheme"], s["arrangements"], tuple(s["features"]))
        return cls(variants, profiles, separability, dict(data["overall"]))  # type: ignore[arg-type]


def compute_fidelity(
    arrangements: Mapping[str, ArrangementCounts],
    profiles: Sequence[Profile],
    scenarios: Mapping[str, ScenarioCounts],
    variants: tuple[str, str],
) -> FidelityReport:
    """The report from one variant's counts each (figures.ArrangementCounts and
    figures.ScenarioCounts, as figures.read_figures counts them), `variants` = (reduced, raw); the
    separability classifier needs the raw variant's per-arrangement tallies. Pure."""
    reduced, _ = variants
    names = {p.id: p.name for p in profiles}
    profile_ids = sorted(set(names) | {pid for counts in arrangements.values() for pid in counts.per_profile})
    figures: dict[str, dict[str, dict]] = {pid: {} for pid in profile_ids}
    for variant in variants:
        per_profile = arrangements[variant].per_profile
        for pid in profile_ids:
            f = per_profile.get(pid, Tally()).figures()
            unp, act = scenarios[variant].actionable.get(pid, (0, 0))
            head = {k: f.pop(k) for k in ("arrangements", "objects", "unplaced_ratio")}
            figures[pid][variant] = {**head, "unp_ratio_actionable": ratio(unp, act), **f}
    declared = {p.id: p.signatures for p in profiles}
    results = {}
    for pid in profile_ids:
        others = [figures[o][RAW] for o in profile_ids if o != pid]
        paper = PAPER_PROFILES.get(pid)
        results[pid] = ProfileFidelity(
            profile_id=pid,
            name=names.get(pid, pid),
            paper_unp_ratio=paper[2] if paper else None,
            by_variant={v: figures[pid][v] for v in variants},
            signatures=judge_signatures(declared.get(pid, ProfileSignatures()), figures[pid][RAW], others),
        )
    totals = {v: arrangements[v].total for v in variants}
    signatures = [s for p in results.values() for s in p.signatures]
    overall = {
        "gt_unplaced_ratio_all_objects": ratio(totals[reduced].unplaced, totals[reduced].objects),
        POOLED_UNPLACED: scenarios[reduced].gt_unplaced_ratio,  # computed once, by figures
        "paper_gt_unplaced_ratio": float(PAPER_GLOBAL["gt_unplaced_ratio"]),
        "raw_unplaced_ratio": ratio(totals[RAW].unplaced, totals[RAW].objects),
        ARRANGEMENTS: totals[RAW].arrangements,
        "degenerate_arrangements": totals[RAW].degenerate,
        "signatures_passed": sum(s.passed is True for s in signatures),
        "signatures_total": len(signatures),
        "signatures_unmeasured": sum(s.passed is None for s in signatures),
        "profiles_passing_all": sum(
            p.signatures_total > 0 and p.signatures_passed == p.signatures_total for p in results.values()
        ),
        PROFILES: len(results),
    }
    separability = separate(arrangements[RAW].tallies)
    return FidelityReport(variants, results, separability, overall)


# ------------------------------------------------------------------ separability


def _features(t: Tally) -> list[float]:
    f = t.figures()
    values = []
    for name in SEPARABILITY_FEATURES:
        v = f[name]
        # No placed object: the shares are 0; no surface holding two objects: nothing is mixed.
        values.append(float(v) if v is not None else (1.0 if name == "category_purity" else 0.0))
    return values


def separate(rows: Sequence[ArrangementTally]) -> Separability:
    """Nearest-centroid accuracy of telling arrangements' profiles apart, held out by user (or by
    arrangement when a profile has a single user), features z-scored on each training fold."""
    profiles = sorted({a.profile_id for a in rows})
    if len(profiles) < 2:
        return Separability(None, None, "none", len(rows))
    x = np.array([_features(a.tally) for a in rows], dtype=float)
    y = np.array([profiles.index(a.profile_id) for a in rows])
    users_per_profile = Counter(p for p, _ in {(a.profile_id, a.user_id) for a in rows})
    by_user = min(users_per_profile[p] for p in profiles) >= 2
    folds = [a.user_id for a in rows] if by_user else [a.arrangement_id for a in rows]
    correct = 0
    for fold in sorted(set(folds)):
        test = np.array([f == fold for f in folds])
        train = ~test
        mean, std = x[train].mean(axis=0), x[train].std(axis=0)
        std[std == 0] = 1.0
        z = (x - mean) / std
        present = [k for k in range(len(profiles)) if (train & (y == k)).any()]
        centroids = np.array([z[train & (y == k)].mean(axis=0) for k in present])
        distances = ((z[test][:, None, :] - centroids[None, :, :]) ** 2).sum(axis=2)
        predicted = np.array(present)[distances.argmin(axis=1)]
        correct += int((predicted == y[test]).sum())
    scheme = "leave-one-user-out" if by_user else "leave-one-arrangement-out"
    return Separability(round(correct / len(rows), 6), round(1 / len(profiles), 6), scheme, len(rows))


# ------------------------------------------------------------------ from a dataset folder


def fidelity_of(figures: DatasetFigures) -> FidelityReport:
    """The report of what `read_figures` counted (card.compute_stats hands it the figures it read)."""
    return compute_fidelity(figures.arrangements, figures.profiles, figures.scenarios, figures.variants)


def fidelity_report(path: Path | str | DatasetLayout) -> FidelityReport:
    """The fidelity report of the dataset folder `path`, from its files alone. Raises InputError
    naming the file (and field) when a file it needs is missing or a profile row is malformed."""
    layout = path if isinstance(path, DatasetLayout) else DatasetLayout.discover(path)
    return fidelity_of(read_figures(layout))


# ------------------------------------------------------------------ rendering

#: the per-variant figures shown in the card's table, with their column titles
TABLE_FIGURES: tuple[tuple[str, str], ...] = (
    ("unplaced_ratio", "unplaced"),
    ("low_share", "low"),
    ("mid_share", "mid"),
    ("high_share", "high"),
    ("enclosed_share", "enclosed"),
    ("distinct_surfaces", "surfaces/arr."),
    ("degenerate", "degenerate"),
    ("category_purity", "purity"),
    ("lone_object_share", "lone"),
    ("consistency", "consistency"),
)


def _mark(passed: bool | None) -> str:
    return {True: "pass", False: "FAIL", None: "n/a"}[passed]


def verdict(report: FidelityReport) -> str:
    """One line: how faithful the dataset is to its profiles (printed at the end of `apor run`)."""
    o, s = report.overall, report.separability
    sep = f"separability {fmt(s.accuracy)} (chance {fmt(s.chance)})" if s.accuracy is not None else "separability n/a"
    return (
        f"profile fidelity: {o['signatures_passed']}/{o['signatures_total']} signatures pass"
        f" ({o['profiles_passing_all']} of {o['profiles']} profiles pass all), {sep},"
        f" {o['degenerate_arrangements']} of {o['arrangements']} arrangements degenerate,"
        f" GT-unplaced {fmt(o['gt_unplaced_ratio_all_objects'])} of all objects (paper {o['paper_gt_unplaced_ratio']:.2f})"
    )


def render_markdown(report: FidelityReport, chart: str | None = None) -> str:
    """The "Profile fidelity" section of the dataset card (heading included); `chart` is the
    relative path of the PNG to show, if there is one."""
    reduced = report.reduced_variant
    o, s = report.overall, report.separability
    lines = [
        "## Profile fidelity",
        "",
        "Whether the arrangements follow their profiles, measured from the files (`apor fidelity`; every",
        "figure is in `stats.json` under `fidelity`). Each profile declares signatures (`signatures:` in",
        "its YAML), judged on its `raw` arrangements: n/a means nothing to measure in this dataset.",
        "",
        f"**{verdict(report)}.**",
        "",
    ]
    if chart:
        lines += [f"![Profile fidelity: signatures per profile]({chart})", ""]
    lines += ["| Profile | Signatures passed | Signatures |", "|---|---:|---|"]
    for p in report.profiles.values():
        sigs = "; ".join(f"{x.name} {fmt(x.value)} {x.expected}: {_mark(x.passed)}" for x in p.signatures) or "none declared"
        lines.append(f"| {p.name} | {p.signatures_passed}/{p.signatures_total} | {sigs} |")
    lines += [
        "",
        f"Table I's unp_ratio (UNPLACED share of the actionable objects of the clean scenarios, `{reduced}`)",
        "beside the paper's:",
        "",
        f"| Profile | unp_ratio ({reduced}) | Paper | unp_ratio (raw) | unplaced share of objects (raw) |",
        "|---|---:|---:|---:|---:|",
    ]
    for p in report.profiles.values():
        r, w = p.by_variant[reduced], p.by_variant[RAW]
        lines.append(
            f"| {p.name} | {fmt(r['unp_ratio_actionable'])} | {fmt(p.paper_unp_ratio)} | "
            f"{fmt(w['unp_ratio_actionable'])} | {fmt(w['unplaced_ratio'])} |"
        )
    for variant in (RAW, reduced):
        lines += [
            "",
            f"Figures of the `{variant}` arrangements (shares of placed objects; degenerate: every placed object on one",
            f"surface with >= {DEGENERATE_MIN_PLACED} placed, or every object UNPLACED):",
            "",
            "| Profile | " + " | ".join(title for _, title in TABLE_FIGURES) + " |",
            "|---|" + "---:|" * len(TABLE_FIGURES),
        ]
        for p in report.profiles.values():
            f = p.by_variant[variant]
            lines.append(f"| {p.name} | " + " | ".join(fmt(f[name]) for name, _ in TABLE_FIGURES) + " |")
    lines += [
        "",
        "Overall:",
        "",
        f"- GT-unplaced ratio, share of all objects of the `{reduced}` arrangements (the paper's 0.17 fits this"
        f" definition): {fmt(o['gt_unplaced_ratio_all_objects'])} (paper {o['paper_gt_unplaced_ratio']:.2f})",
        f"- GT-unplaced ratio, pooled actionable objects of the `{reduced}` clean scenarios:"
        f" {fmt(o[POOLED_UNPLACED])}",
        f"- Unplaced share of all objects of the `raw` arrangements: {fmt(o['raw_unplaced_ratio'])}",
        f"- Degenerate `raw` arrangements: {o['degenerate_arrangements']} of {o['arrangements']}",
        f"- Profile separability ({s.scheme}, nearest centroid over {', '.join(s.features)}):"
        f" accuracy {fmt(s.accuracy)} against chance {fmt(s.chance)}",
    ]
    return "\n".join(lines) + "\n"


def render_chart(report: FidelityReport, path: Path) -> None:
    """One PNG: profiles x signature figures, each cell the raw value coloured pass / fail / n/a
    (blank: not declared). Needs matplotlib (the `report` extra). Same report, same bytes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap

    from apor.llm.untrusted import escape_controls

    names = [n for n in ProfileSignatures.model_fields if any(s.name == n for p in report.profiles.values() for s in p.signatures)]
    profiles = list(report.profiles.values())
    codes = np.full((len(profiles), max(1, len(names))), 0.0)
    fig, ax = plt.subplots(figsize=(1.1 * max(4, len(names)) + 2, 0.45 * len(profiles) + 1.6), dpi=100)
    for i, p in enumerate(profiles):
        for s in p.signatures:
            j = names.index(s.name)
            codes[i, j] = {True: 1, False: 2, None: 3}[s.passed]
            ax.text(j, i, fmt(s.value), ha="center", va="center", fontsize=8)
    colours = ListedColormap(["#ffffff", "#9fd89f", "#f2a0a0", "#d9d9d9"])
    ax.imshow(codes, cmap=colours, vmin=0, vmax=3, aspect="auto")
    ax.set_xticks(range(len(names)), [n.replace("_", " ") for n in names], rotation=35, ha="right", fontsize=8)
    # A name from a file may hold control characters: drawn as visible escapes, not missing glyphs.
    labels = [f"{escape_controls(p.name)} {p.signatures_passed}/{p.signatures_total}" for p in profiles]
    ax.set_yticks(range(len(profiles)), labels, fontsize=8)
    ax.set_title("Profile signatures on raw arrangements (green pass, red fail, grey n/a)", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png", metadata={"Software": None})
    plt.close(fig)


def chart_available() -> bool:
    """matplotlib (the `report` extra) is installed."""
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        return False
    return True
