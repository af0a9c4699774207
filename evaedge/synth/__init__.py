"""The synthetic event generator: textured scenes under known motion, an event-camera model, and
exact, time-dense ground-truth flow (`evaedge synth`; training and test data, nothing downloaded)."""

from evaedge.synth.recording import (SynthConfig, generate, iter_chunks, random_recording,
                                     randomized_config, scene_for, synthesize)

__all__ = ["SynthConfig", "generate", "iter_chunks", "random_recording", "randomized_config",
           "scene_for", "synthesize"]
