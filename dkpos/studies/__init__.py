"""dkpos.studies: experiments above the stages, which may import any stage.

- :mod:`~dkpos.studies.distal`: the end-effector measured at the distal tip of the motion blobs,
  and the tracker that associates it (:func:`~dkpos.studies.distal.track_distal`).
- :mod:`~dkpos.studies.tracking_accuracy`: EEC accuracy of the trackers on simulated sequences.

The positioning pipeline uses none of it; import the modules themselves (the package imports
nothing, so ``import dkpos.studies`` stays light).
"""
