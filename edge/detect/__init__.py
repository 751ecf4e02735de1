"""Object detection for YOLO-family ONNX exports (onnxruntime on CPU): letterbox, decode, NMS, tiling."""

from edge.detect.onnx_detector import Detections, ModelError, OnnxDetector

__all__ = ["Detections", "ModelError", "OnnxDetector"]
