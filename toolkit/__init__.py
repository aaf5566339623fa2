"""toolkit: a research bench for image-based talking heads.

Importing this package is cheap: it imports numpy at most. The heavy libraries (torch, umap,
cv2, h5py, matplotlib) are imported inside the functions that need them.
"""

__version__ = "0.1.0"

#: Entry-point group of feature-space plugins (FeatureExtractor classes).
FEATURES_GROUP = "toolkit.features"
#: Entry-point group of selector plugins (Selector classes).
SELECTORS_GROUP = "toolkit.selectors"

__all__ = ["__version__", "FEATURES_GROUP", "SELECTORS_GROUP"]
