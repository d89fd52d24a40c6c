"""Commissioning tool: stereo ground truth, decoder fine-tuning, verification and install."""
