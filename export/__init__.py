"""ONNX export and validation of trained policies (the export issue builds it)."""
