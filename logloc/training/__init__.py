"""Training: the hybrid descriptor (posed traversals, tuple mining, the loop, checkpoints), the
generic descriptor and its fine-tuning, and the segmenters.

The package re-exports nothing: import from its modules (``logloc.training.loop.train``,
``logloc.training.config.preset``, ...). Its ``__init__`` stays empty on purpose, because
``logloc.training.cli`` and ``logloc.training.seg_config`` are imported by every `logloc`
call to build its parser and must not import torch.
"""
