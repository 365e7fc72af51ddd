"""Ablation: the neighbour encoder 32 wide (the ModelConfig default) instead of 64."""
import importlib.util
from pathlib import Path

_spec = importlib.util.spec_from_file_location("_ablation_base", Path(__file__).with_name("_base.py"))
_base = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_base)


def get_config():
    return _base.variant(model={"nbr_hidden": 32})
