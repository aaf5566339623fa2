"""The built-in landmark sources (entry-point group ``toolkit.landmarks``), one module each:

* :mod:`toolkit_plugins.landmarks.dlib_`: ``dlib68``, dlib's HOG face detector and 68-point
  shape predictor on every frame (needs ``toolkit[landmarks]``);
* :mod:`toolkit_plugins.landmarks.files`: ``openface-csv`` and ``points-csv``, the points
  another tool wrote;
* :mod:`toolkit_plugins.landmarks.lbp`: ``lbp``, scikit-image's LBP face cascade in the first
  frame and a rigid head tracker (the fallback that needs no extra).

They use only :mod:`toolkit.ingest.landmarks`, the module every landmark plugin imports.
"""
