"""``clue-ai cache verify``: check every entry of a feature store against its checksum."""

from __future__ import annotations

import json
from pathlib import Path

import click

from clue_ai.cli.common import state
from clue_ai.errors import ConfigError


@click.group("cache")
def cache_group() -> None:
    """The feature store (backbone features and MFCCs cached on disk)."""


@cache_group.command("verify")
@click.option(
    "--cache",
    "--cache-dir",
    "cache",
    type=click.Path(path_type=Path),
    default=None,
    help="Feature store root (default $CLUE_AI_CACHE or ./cache/features).",
)
@click.option("--fix", is_flag=True, help="Delete corrupt entries, wrong keys and stale temporary files.")
@click.option("--json", "as_json", is_flag=True, help="Print the report as JSON.")
def verify_command(cache: Path | None, fix: bool, as_json: bool) -> None:
    """Read every entry, verify its CRC-32, its folder's key and leftovers; exit 1 if problems remain.

    Deleted entries are recomputed by the next run that needs them.
    """
    from clue_ai.features.store import STORE_VERSION, default_cache_dir, verify_store

    root = cache or default_cache_dir()
    if not any((root / kind).is_dir() for kind in ("visual", "mfcc")):  # a parent or a stray folder verifies nothing
        raise ConfigError(f"no feature store at {root}: it has no visual/ or mfcc/ folder (pass --cache DIR)")
    report = verify_store(root, fix=fix)
    cli = state()
    if as_json:
        cli.out.print(json.dumps(report.to_dict(), indent=2), markup=False)
    else:
        cli.out.print(
            f"{root}: {report.entries} entries verified ({report.bytes / 1e6:.1f} MB), {len(report.corrupt)} corrupt, "
            f"{len(report.bad_keys)} bad keys, {len(report.stale_temporaries)} stale temporary files, "
            f"{report.unchecked} unchecked old entries (.npy of store version 1; this store is version {STORE_VERSION})"
            + (f"; removed {report.removed} files" if fix else ""),
            markup=False,
        )
        for path in (*report.corrupt, *report.bad_keys, *report.stale_temporaries):
            cli.err.print(f"  {'removed' if fix else 'problem'}: {path}", markup=False)
    if report.problems:
        raise SystemExit(1)
