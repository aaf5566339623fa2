"""toolkit: a research bench for image-based talking heads.

The subpackages follow the data path (DESIGN.md):

    data (database, alignments, phones)
      -> features (a plugin's coordinates + geometry, scaled to natural frame steps)
      -> selection (targets, costs, lattice, a selector plugin's path)
      -> evaluation (re-synthesis of held-out recordings, metric plugins, statistics, training)
      -> report (HTML and Markdown from a results file) -> survey (subjective tests)

with ingest (recording -> database) and animate (text -> video) beside evaluation, the
built-in speaker beside features and selection, and commands (the CLI) on top. Plugins are
found through the entry-point groups declared here.

Importing this package is cheap: it imports nothing. The heavy libraries (torch, umap, cv2,
h5py, matplotlib) are imported inside the functions that need them.
"""

__version__ = "0.1.0"

#: Entry-point group of feature-space plugins (FeatureExtractor classes).
FEATURES_GROUP = "toolkit.features"
#: Entry-point group of selector plugins (Selector classes).
SELECTORS_GROUP = "toolkit.selectors"
#: Entry-point group of metric plugins (Metric classes, :mod:`toolkit.evaluation.metrics`).
METRICS_GROUP = "toolkit.metrics"
#: Entry-point group of landmark sources (LandmarkSource classes,
#: :mod:`toolkit.ingest.landmarks`): facial points of every video frame for `toolkit ingest`.
LANDMARKS_GROUP = "toolkit.landmarks"
#: What a metric may need of a scored sequence (its ``needs``): the recorded and synthesised
#: mouth images, their geometry (mouth height and width), mouth landmarks, true articulation,
#: the recording's audio, their coordinates in the feature space under test, the time the
#: selection took, and the phone label of every recorded frame (the targets).
METRIC_NEEDS = ("images", "geometry", "landmarks", "articulation", "audio", "features",
                "timing", "phones")

__all__ = ["__version__", "FEATURES_GROUP", "SELECTORS_GROUP", "METRICS_GROUP",
           "LANDMARKS_GROUP", "METRIC_NEEDS"]
