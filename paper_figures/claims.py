"""Shared by the figures' claims tables: one verdict for a claim checked case by case."""

from __future__ import annotations


def verdict(held: int, of: int) -> str:
    """"reproduced" when the claim held in all ``of`` cases (and there was one), "partly"
    when in some, "not reproduced" when in none."""
    return "reproduced" if of and held == of else ("partly" if held else "not reproduced")
