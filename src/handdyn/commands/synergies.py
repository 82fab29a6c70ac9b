"""``handdyn synergies``: kinematic synergies of a folder of recordings over every recorded channel, in
either of the field's two conventions (:mod:`handdyn.analysis.synergies`)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from . import _options as O

#: the reach-to-grasp file names: s<subject>_o<k>-<object>_r<repetition>
DEFAULT_PATTERN = r"s(?P<subject>\d+)_o\d+-(?P<object>[A-Za-z0-9-]+)_r(?P<repetition>\d+)"


def run_synergies(folder: Path, out: Path, *, convention: str = "movements", group: str | None = None,
                  name_pattern: str | None = DEFAULT_PATTERN, exclude=(), n_samples: int = 100,
                  hold_s: float = 0.2, glob: str = "*", force: bool = False) -> dict:
    """Library entry point of ``handdyn synergies``; returns the summary.  ``group``: comma-separated label
    names (default the convention's unit: subject for postures, subject and object for movements; ``""``
    pools every recording)."""
    import re

    from ..analysis import synergies as S
    from ..core.io import file_sha256, find_trials
    from ..core.results import OutputDir, provenance
    from ..errors import InputError

    if convention not in S.CONVENTIONS:
        raise InputError(f"--convention must be one of {', '.join(S.CONVENTIONS)}, not {convention!r}")
    if name_pattern:
        try:
            re.compile(name_pattern)
        except re.error as e:
            raise InputError(f"--name-pattern is not a valid regular expression: {e}") from None
    files = [p for p in find_trials(folder) if p.suffix.lower() == ".csv" and (glob == "*" or p.match(glob))]
    if not files:
        raise InputError("no trial CSV" + (f" matches --glob {glob!r}" if glob != "*" else ""), file=folder)
    keys = S.DEFAULT_GROUP[convention] if group is None else tuple(k.strip() for k in group.split(",") if k.strip())
    recs = [S.read_recording(f, name_pattern) for f in files]
    results = S.group_synergies(recs, convention, group_by=keys, n_samples=n_samples, hold_s=hold_s,
                                exclude=list(exclude))
    vaf = S.vaf_table(results, keys)
    summary = {
        "command": "synergies", **provenance(),
        "input": {"folder": str(folder), "n_recordings": len(recs), "sha256": {f.name: file_sha256(f) for f in files}},
        "settings": {"convention": convention, "group_by": list(keys), "exclude": list(exclude),
                     "n_samples": n_samples if convention == "movements" else None,
                     "hold_s": hold_s if convention == "postures" else None, "name_pattern": name_pattern},
        "channels": list(results[0].channels),
        "dropped_constant": {"/".join(r.group) or "all": list(r.dropped) for r in results if r.dropped},
        "n_groups": len(results),
        "vaf_leading3_percent": {"mean": float(vaf["vaf_cum3"].mean()), "min": float(vaf["vaf_cum3"].min()),
                                 "max": float(vaf["vaf_cum3"].max())},
        "vaf1_percent": {"mean": float(vaf["vaf1"].mean()), "min": float(vaf["vaf1"].min()),
                         "max": float(vaf["vaf1"].max())},
        "units": {"angles": "deg", "vaf": "percent", "loading": "1 (unit vectors)"},
    }
    with OutputDir(out, force=force) as od:
        od.write_csv("vaf.csv", vaf)
        od.write_csv("vectors.csv", S.vectors_table(results, keys))
        od.savefig("synergies.png", S.synergy_figure(results, f"{convention}, per {' x '.join(keys) or 'folder'}"))
        od.write_json("summary.json", summary)
    return summary


def register(app: typer.Typer) -> None:
    @app.command("synergies")
    def synergies(
        folder: Path = typer.Argument(..., help="Folder of trial CSV files (time + angle channels, deg)."),
        out: Path = O.OutOpt,
        convention: str = typer.Option("movements", "--convention",
                                       help="'movements': SVD of time-normalised repetitions concatenated per "
                                            "group (West & Hogan); 'postures': PCA of final postures (Santello "
                                            "et al. 1998)."),
        group: Optional[str] = typer.Option(None, "--group", help="Comma-separated labels that define a group "
                                            "(default: subject,object for movements, subject for postures; '' "
                                            "pools all)."),
        name_pattern: str = typer.Option(DEFAULT_PATTERN, "--name-pattern",
                                         help="Regex with named groups that extracts labels from file names."),
        exclude: list[str] = typer.Option([], "--exclude", help="Leave channels out (fnmatch pattern, "
                                          "repeatable), e.g. --exclude '*_dip' for a glove's derived DIP."),
        samples: int = typer.Option(100, "--samples", help="Samples per repetition after time normalisation."),
        hold: float = typer.Option(0.2, "--hold", help="Seconds at the end averaged into a posture (s)."),
        glob: str = typer.Option("*", "--glob", help="Only files whose name matches this pattern."),
        force: bool = O.ForceOpt,
        quiet: bool = O.QuietOpt,
    ):
        """Kinematic synergies (PCA) over every channel of the recordings, per group.

        Writes OUT/vaf.csv (per group: VAF of components 1-3 and their sum, percent), OUT/vectors.csv (the
        first three synergy vectors), OUT/synergies.png and OUT/summary.json.
        """
        s = run_synergies(folder, out, convention=convention, group=group, name_pattern=name_pattern,
                          exclude=exclude, n_samples=samples, hold_s=hold, glob=glob, force=force)
        if not quiet:
            v = s["vaf_leading3_percent"]
            typer.echo(f"{s['n_groups']} groups, {len(s['channels'])} channels: components 1-3 account for "
                       f"{v['mean']:.1f} % (range {v['min']:.1f}-{v['max']:.1f} %); wrote {out}")
