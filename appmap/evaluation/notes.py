"""The explanations of the report: why the measured figures differ from the papers'."""

from __future__ import annotations

__all__ = ["explanations"]


def explanations(document: dict) -> str:
    """Markdown text explaining the differences, from a run's JSON document."""
    return ""
