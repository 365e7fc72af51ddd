"""configs/robot_ethucy.py as first built: the Kalman base alone (cv_base="kalman"), raw inputs, every replica
with all three noises, a quarter of the windows with short histories (its runs: README "On a robot's own tracks").
All before the standing replica (noise.standing=0)."""
import dataclasses

from configs.robot_ablation.adaptive_still_ar_slow_scene import get_config as base  # before standing, still_average


def get_config():
    cfg = base()
    return dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, cv_base="kalman", smooth_inputs=False,
                                                          still_filter=False, ar_filter=False, slow_filter=False, scene_noise=False),
                               noise=dataclasses.replace(cfg.noise, p_off=0.0, short_history=0.25,
                                                         clean_short_history=0.0))
