"""Multi-object tracking data, scoring and tracking-by-detection peers.

Submodules (imported on demand, so ``import jitgym.tracking`` stays cheap):

- :mod:`jitgym.tracking.data`: the common :class:`~jitgym.tracking.data.sequence.MotSequence`
  type, readers / writers for MOTChallenge, VisDrone2019-MOT and UAVDT, and the torch clip
  sampler (:mod:`jitgym.tracking.data.clips`, needs torch).
- :mod:`jitgym.tracking.evaluation`: TrackEval scoring and the camera-shake (jitter) analysis.
- :mod:`jitgym.tracking.comparison`: two trackers' scores compared by a paired bootstrap over
  the sequences.
- :mod:`jitgym.tracking.peers`: SORT, ByteTrack, OC-SORT and BoT-SORT from the ``trackers``
  package, fed by a noisy ground-truth detector.
- :mod:`jitgym.tracking.commands`: the ``jitgym track ...`` command group.
"""
