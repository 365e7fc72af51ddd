"""Several futures on ETH/UCY: configs/ethucy.py with a mixture density head of K = 20 modes (the field's
best-of-20 comparison; `--set model.modes=6` for the robot's K).

    python -m eval.benchmark --data ../shared/data/eth_ucy --config configs/ethucy_modes.py --workdir runs/ethucy_k20
    python -m eval.calibration --model ethucy:K20=runs/ethucy_k20 --out runs/calibration_k20
    python -m eval.calibration --model ethucy:K20=runs/ethucy_k20 --split val --out runs/calibration_k20_val

Each mode has a probability and a 2-D Gaussian per future step (export/robot/mixture.py); training is
winner-takes-all: the mean-Euclidean loss of the mode closest to the future, plus train.nll_weight times its
Gaussian negative log-likelihood, plus the cross-entropy of the mode probabilities on that mode. 12 epochs
(not 6: on the val windows of eth, hotel and zara1 the most likely mode went 0.471/1.050 -> 0.463/1.034, best of
20 level), and the context label of data.label_rule "robust" (data_prep/label_rule.py: stable under tracker
jitter and spread over the classes on real scenes; the thesis rule calls 96 % of ETH/UCY windows "mixed"). Mirror
averaging is off (the mean of two mixtures is a mixture of 2K modes; not built yet). The LSTM decoder is 128
units wide (model.decoder_hidden; the schema's 64 elsewhere): it writes 5 numbers per mode and step, 100 at
K = 20. At 128 units the val windows of the 5 folds (eval.calibration --split val) were better in both
trainings (seeds 0 and 1) of both models: most likely mode 0.4671/1.0348 -> 0.4639/1.0280, best of 20
0.1873/0.3314 -> 0.1855/0.3278 (the mean of the 4 seed-model pairs; every pair better, one level on best-of-20
FDE), NLL better in 2 of the 4; per tick at 20 people up to 0.8 ms more, within the host's noise (K = 6 and 20
under their 5 and 10 ms). A 128-unit encoder beside it was not better on val and worse on test (README "Predicted
uncertainty", "A wider decoder"). The benchmark's table is the most likely mode's; eval.calibration scores the
mixture (best-of-K, NLL, coverage, area). Results: README "Predicted uncertainty (calibration)".
"""
import dataclasses

from configs.ethucy import get_config as base


def get_config():
    cfg = base()
    return dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, modes=20, mirror_average=False,
                                                              decoder_hidden=128),
                               train=dataclasses.replace(cfg.train, epochs=12),
                               data=dataclasses.replace(cfg.data, label_rule="robust"))
