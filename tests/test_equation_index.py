"""The paper-equation index (jcbf.model's docstring): one row per equation label of the
seed paper, each naming a function or class that exists."""

from __future__ import annotations

import importlib
import re
from pathlib import Path

import pytest

import jcbf.model

SEED = Path(__file__).resolve().parents[2] / "shared" / "seed"


def _rows():
    doc = jcbf.model.__doc__
    table = doc[doc.index("Paper-equation index"):]
    return re.findall(r"^``(eq:[^`]+)``\s+:(?:func|class|mod):`~?([\w.]+)`", table, re.M)


def test_each_row_has_one_label_and_an_existing_target():
    rows = _rows()
    labels = [label for label, _ in rows]
    assert len(labels) == len(set(labels)) >= 20
    for _, target in rows:
        module, _, name = target.rpartition(".")
        assert hasattr(importlib.import_module(module), name), target


def test_every_equation_of_the_paper_is_indexed():
    papers = sorted(SEED.glob("*.txt")) if SEED.is_dir() else []
    if not papers:
        pytest.skip("the seed paper (../shared/seed) is not beside this checkout")
    labels = set(re.findall(r"\\label\{(eq:[^}]+)\}", papers[0].read_text()))
    assert labels == {label for label, _ in _rows()}
