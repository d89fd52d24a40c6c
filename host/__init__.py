"""The daemon: reads the patch over serial, runs the ONNX model, serves shapes on a local socket.

Depends on numpy, pyserial and onnxruntime only; never imports torch, OpenCV or the other subpackages.
"""
