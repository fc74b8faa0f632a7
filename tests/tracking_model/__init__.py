"""Tests of the JitTrack model package (``jitgym.tracking.model``)."""
