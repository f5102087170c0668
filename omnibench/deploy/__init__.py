"""Deployment: ONNX export (:mod:`.onnx_export`), the TensorRT 10.3 operator check (:mod:`.trt_ops`),
backend runners for timing (:mod:`.runners`) and the TensorRT engine backend (:mod:`.tensorrt_backend`).

Submodules import torch/onnx/tensorrt lazily; importing this package is cheap.
"""
