"""The synthetic data generator (``favor data generate``): random tabletop tasks through the whole pipeline.

:mod:`~favor.datagen.scenes` lays out a scene and its task, :mod:`~favor.datagen.settle` settles
it with MuJoCo, :mod:`~favor.datagen.instructions` words the task, :mod:`~favor.datagen.clutter`
fills the free space along the avatar's path, :mod:`~favor.datagen.sample` makes one sample and
:mod:`~favor.datagen.runner` runs many, resumably, in worker processes.  docs/dataset.md.
"""
