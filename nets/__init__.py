"""Torch networks: IRHairNet (occupancy + orientation fields) and GrowingNet (strands).

``nets`` may import ``kernels``, never ``pipeline``.
"""
from .growingnet import GrowingNet, load_growingnet
from .irhairnet import IRHairNet, IRHairNetConfig, encode_inputs, load_irhairnet, predict_fields

__all__ = ["GrowingNet", "IRHairNet", "IRHairNetConfig", "encode_inputs", "load_growingnet",
           "load_irhairnet", "predict_fields"]
