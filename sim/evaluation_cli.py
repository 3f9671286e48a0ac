"""``weedmap-agent represent`` and ``weedmap-agent recommend``: the paper's offline evaluation.

``represent`` trains the GP on random 150 px crops of a field, renders the grid map, builds
every representation and writes the fidelity table; ``recommend`` prints the field features and
the representation the paper's guidance (its Table 5) suggests.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from rich.console import Console
from rich.table import Table

from agent.config import ConfigError
from agent.outdir import output_directory
from sim.field import FieldError


def _gsd(text: str) -> float:
    """``--gsd-m``: the mission file's range for a label image's ground sample distance."""
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not 0.001 <= value <= 1.0:  # NaN fails this too
        raise argparse.ArgumentTypeError(f"expected metres a pixel in [0.001, 1], got {text!r}")
    return value


def _field_path(text: str, gsd_m: float) -> Path:
    """The label image the command reads, checked from its header first (the mission file's caps,
    with the paper's 7 m and 33° footprint as the smallest field)."""
    from agent.config import CameraConfig, VehicleConfig
    from agent.preflight import check_label_image

    path = Path(text)
    if not path.is_file():
        raise ConfigError([f"no such image: {path}"], source="field")
    check_label_image(
        path, gsd_m, key="FIELD", alt_m=VehicleConfig().alt_m, fov_deg=CameraConfig().fov_deg, source=str(path)
    )
    return path


def cmd_represent(args: argparse.Namespace) -> int:
    from sim.fidelity import run_fidelity

    out = output_directory(args.out, "--out") if args.out else Path("runs") / f"represent-{Path(args.field).stem}"
    try:
        table = run_fidelity(_field_path(args.field, args.gsd_m), args.gsd_m, out, trials=args.trials, seed=args.seed)
    except FieldError as exc:
        raise ConfigError([str(exc)], source=args.field) from None
    Console().print(table.read_text())
    Console(stderr=True).print(f"wrote {out}")
    return 0


def cmd_recommend(args: argparse.Namespace) -> int:
    from sim.features import recommend

    try:
        rec = recommend(_field_path(args.field, args.gsd_m), args.gsd_m)
    except FieldError as exc:
        raise ConfigError([str(exc)], source=args.field) from None
    table = Table(title=f"field features of {args.field}", show_header=False)
    for key, value in rec.features.as_dict().items():
        table.add_row(key, f"{value:.4g}" if isinstance(value, float) else str(value))
    console = Console()
    console.print(table)
    console.print(f"recommended representation: [bold]{rec.representation}[/bold] (alternative: {rec.alternative})")
    if rec.avoid:
        console.print(f"avoid: {', '.join(rec.avoid)}")
    console.print(f"why: {rec.reason}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add the two commands to the ``weedmap-agent`` parser."""
    rep = sub.add_parser("represent", help="fidelity of the six representations on a field (the paper's Tables 2-3)")
    rep.add_argument("field", help="WeedMap-style label PNG (weed red, crop green, background black)")
    rep.add_argument("--gsd-m", type=_gsd, default=0.0104, help="ground sample distance, m/px [0.001, 1]")
    rep.add_argument("--trials", type=int, default=3, help="GP training draws to average over")
    rep.add_argument("--seed", type=int, default=0)
    rep.add_argument("--out", help="output folder (default runs/represent-<field>)")
    rep.set_defaults(func=cmd_represent)
    rec = sub.add_parser("recommend", help="field features and the representation the paper's guidance suggests")
    rec.add_argument("field", help="WeedMap-style label PNG")
    rec.add_argument("--gsd-m", type=_gsd, default=0.0104, help="ground sample distance, m/px")
    rec.set_defaults(func=cmd_recommend)
