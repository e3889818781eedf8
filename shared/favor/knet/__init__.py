"""KNET: learned grasp and place keyframes (a conditional VAE on the object's BPS), issue 12.

:mod:`~favor.knet.features` is the input/output contract shared by training and serving.
"""
