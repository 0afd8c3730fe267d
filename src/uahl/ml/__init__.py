"""Machine-learning branch: Informer*, vanilla Informer, data-driven baselines, trainer.

Modules follow the paper's "Machine Learning Model" section: :mod:`~uahl.ml.embedding`
(Φ + positional encoding), :mod:`~uahl.ml.attention` (ProbSparse, Eq. 2–3, and full
attention), :mod:`~uahl.ml.encoder` (self-attention + distilling), :mod:`~uahl.ml.decoder`,
:mod:`~uahl.ml.student_t` (Eq. 4–5), :mod:`~uahl.ml.informer` (the models and
:class:`InformerConfig`), :mod:`~uahl.ml.baselines`, :mod:`~uahl.ml.trainer` (its epoch
loop :mod:`~uahl.ml.train_loop`, its run state and resume :mod:`~uahl.ml.train_state`),
:mod:`~uahl.ml.checkpoint`, :mod:`~uahl.ml.distributed`, :mod:`~uahl.ml.pipeline`.
Heavy imports stay in those modules; this package imports nothing at load time.
"""
