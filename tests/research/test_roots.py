"""Every research module that names the checkout's root (ROOT: outputs, PYTHONPATH of Ray workers) names it."""
import importlib
import re

import pytest

from tests.conftest import ROOT

MODULES = sorted(".".join(p.relative_to(ROOT).with_suffix("").parts) for p in (ROOT / "research").rglob("*.py")
                 if re.search(r"^ROOT = ", p.read_text(), re.M))


def test_the_modules_that_name_a_root_are_found():
    assert "research.jobs" in MODULES and len(MODULES) >= 5, MODULES


@pytest.mark.parametrize("module", MODULES)
def test_root_is_the_checkout(module):
    assert importlib.import_module(module).ROOT == ROOT
