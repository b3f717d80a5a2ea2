"""Argument types and file names shared by the command lines (``mvdhpe`` and ``mvdhpe bench``)."""

from __future__ import annotations

import argparse

ASSOCIATIONS_FILE = "associations.json"


def parse_sizes(text: str) -> tuple[int, ...]:
    """ "512" or "256,512" -> detector input sizes."""
    from .config import check_setting
    from .errors import InputError

    try:
        sizes = tuple(int(v) for v in text.split(","))
    except ValueError:
        raise InputError(
            f"--input-size takes integers separated by commas (e.g. 512 or 256,512), got {text!r}"
        ) from None
    check_setting("--input-size", list(sizes), "detect", "input_size")
    return sizes


def seed_arg(text: str) -> int:
    """argparse type of ``--seed``: a whole number from 0 to 2**32 - 1."""
    from .config import check_setting
    from .errors import InputError

    try:
        seed = int(text)
        check_setting("seed", seed, "", "seed")
    except (ValueError, InputError) as exc:
        raise argparse.ArgumentTypeError(f"must be a whole number from 0 to 4294967295, got {text!r}") from exc
    return seed


def parse_ints(text: str, flag: str, lowest: int = 1) -> tuple[int, ...]:
    """ "300,1000" -> (300, 1000): whole numbers of at least ``lowest`` separated by commas."""
    from .errors import InputError

    try:
        values = tuple(int(v) for v in text.split(","))
    except ValueError:
        values = ()
    if not values or min(values) < lowest:
        what = "positive whole numbers" if lowest == 1 else f"whole numbers of at least {lowest}"
        raise InputError(f"{flag} takes {what} separated by commas (e.g. 300,1000), got {text!r}")
    return values
