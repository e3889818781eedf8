"""INET: the learned in-betweening network (the paper's "In-Betweening Motion Generation").

A modified GOAL MNet: from the last :data:`~favor.inet.features.HISTORY` frames' pose, the body
shape, the current positions and velocities of a body vertex subset, the hand-to-keyframe offsets
and the BPS of the keyframe hand, a small MLP predicts the changes of the next
:data:`~favor.inet.features.HORIZON` frames.  Two models: ``0g`` (rest -> grasp) and ``gp``
(grasp -> place, the object in hand).

- :mod:`favor.inet.features` -- the input and output vectors (one definition for training and rollout);
- :mod:`favor.inet.windows` -- training windows from dataset sequences (mirroring, yaw jitter);
- :mod:`favor.inet.model` -- the network (torch), :mod:`favor.inet.train` -- training and checkpoints;
- :mod:`favor.inet.export` -- ONNX export, :mod:`favor.inet.runtime` -- onnxruntime inference;
- :mod:`favor.inet.rollout` -- the autoregressive rollout with eq. 5 after every chunk.
"""
