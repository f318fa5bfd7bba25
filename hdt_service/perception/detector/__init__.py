"""The live 2D detector ``hdt-detect``: MediaPipe Pose on a video or camera -> ``keypoints2d`` on the bus.

It runs as its own process in its own environment (``make detector`` builds
``.venv-detector``): ``mediapipe==0.10.21``, the last release whose wheel ships
the pose model, pins numpy < 2, which the main environment cannot share. So
nothing in this package imports torch or the lifter, and its modules import
only numpy, OpenCV, mediapipe (:mod:`.pose`, lazily), Zenoh through
:mod:`hdt_service.twin.bus`, and the numpy-only :mod:`hdt_service.skeleton`.

* :mod:`.mapping`: MediaPipe's 33 landmarks -> H36M-17 with confidences (pure numpy,
  tested in the main environment);
* :mod:`.frames`: timestamped frames from a video file or a camera (OpenCV);
* :mod:`.pose`: the MediaPipe Pose wrapper;
* :mod:`.cli`: the ``hdt-detect`` command.
"""
