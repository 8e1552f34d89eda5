"""Exported policies: the policy update as an ONNX graph and a backend that runs it.

    omega0 export onnx --checkpoint DIR --out DIR          (omega0.export.onnx.export_onnx)
    OnnxPolicy.load(DIR)                                   (sample_actions like Omega0Policy)
"""

from omega0.export.onnx import OnnxPolicy, export_onnx, load_policy

__all__ = ["OnnxPolicy", "export_onnx", "load_policy"]
