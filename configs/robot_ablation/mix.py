"""configs/robot_ethucy.py as chosen before the adaptive filter: the learned mix of the last step and one Kalman
filter (cv_base="mix"), raw inputs, no clean short histories.
All before the standing replica (noise.standing=0)."""
import dataclasses

from configs.robot_ablation.adaptive_still_ar_slow_scene import get_config as base  # before standing, still_average


def get_config():
    cfg = base()
    return dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, cv_base="mix", smooth_inputs=False,
                                                          still_filter=False, ar_filter=False, slow_filter=False, scene_noise=False),
                               noise=dataclasses.replace(cfg.noise, clean_short_history=0.0))
