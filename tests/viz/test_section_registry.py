"""Every file kind that ``neuralatlas.load`` reads has a report section writer that imports."""
import importlib
import inspect
import re

import neuralatlas
from neuralatlas.viz.sections import SECTION_WRITERS


def test_every_loadable_kind_has_an_importable_section_writer():
    kinds = set(re.findall(r'kind == "(\w+)"', inspect.getsource(neuralatlas._load)))
    assert len(kinds) >= 7
    assert kinds <= set(SECTION_WRITERS), f"no report sections for {sorted(kinds - set(SECTION_WRITERS))}"
    for kind, target in SECTION_WRITERS.items():
        module, _, name = target.partition(":")
        assert callable(getattr(importlib.import_module(module), name)), kind
