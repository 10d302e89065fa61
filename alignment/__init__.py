"""The GTCC aligner: pairs demonstrations that were never recorded together.

Modules: `frames` (episodes of a store as small normalised frame tensors), `model` (the per-frame
encoder and its context-dependent drop head), `losses` (TCC cycle-back regression and the GTCC
extensions: Gaussian-mixture soft neighbours, learned drops), `dtw` (monotone alignment, frame maps,
confidence, progress), `metrics` (frame error, Kendall's tau, progress error), `warps` (random
monotone time warps with pauses, whose true map is known), `train` (the training loop), `stage`
(`djepa data align`: stores in, pairs store out) and `evaluate` (`djepa data align-eval`).
"""
