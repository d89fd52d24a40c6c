"""The network, meta-learning training, decoder adaptation, ONNX export and the shipped base model."""
