"""The ``knet`` keyframe engine: KNET's samples scored and refined, the optimizer as the fallback.

See :mod:`favor.keyframes.engines.knet.engine`.  The network itself (model, training, ONNX export,
the onnxruntime :class:`favor.knet.runtime.KnetRuntime`) is :mod:`favor.knet`.
"""

from favor.keyframes.engines.knet.engine import KnetEngine, gate_failures, score_grasps, score_places

__all__ = ["KnetEngine", "gate_failures", "score_grasps", "score_places"]
