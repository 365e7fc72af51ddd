"""Candidate: configs/robot_ethucy.py with replicas that also hold one kind of noise alone or clean
positions with short histories (noise.p_off=0.5) and more short histories (0.35)."""
import dataclasses

from configs.robot_ethucy import get_config as base


def get_config():
    cfg = base()
    return dataclasses.replace(cfg, noise=dataclasses.replace(cfg.noise, p_off=0.5, short_history=0.35))
