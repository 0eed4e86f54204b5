"""ONNX export of trained policies, with the metadata the controller reads, and their validation."""
