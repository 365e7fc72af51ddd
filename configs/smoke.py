"""Smoke: everything shrunk so that the whole job runs quickly (the tests use it).

Run:  python train.py --config configs/smoke.py --workdir /tmp/ctxjax-smoke
"""
from configs.schema import Config, DataConfig, ModelConfig, SimConfig, TrainConfig


def get_config() -> Config:
    return Config(
        sim=SimConfig(n_scenes=6, duration_s=16.0, n_people=8),
        data=DataConfig(t_obs=4, t_pred=3, stride=2),
        model=ModelConfig(lstm_hidden=8, lstm_layers=2, ctx_hidden=4, dense_hidden=(16, 8)),
        train=TrainConfig(batch_size=16, epochs=2, checkpoint_every=5),
    )
