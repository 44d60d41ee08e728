"""Bayesian core: Dirichlet class evidence, Normal-Gamma friction, and moment-matched probe updates.

Pure numpy, vectorised over leading axes; arrays over map elements are (..., k). The package exports the
update a probe makes (``bmm_update``: one friction measurement, eq. 7-13 as corrected; ``bmm_update_sequence``:
several in order), the vision update (``add_vision_evidence``, eq. 4), the class belief
(``class_probabilities``, eq. 5, ``entropy``) and the friction mixture (``friction_mean``,
``friction_variance``, ``friction_pdf``, eq. 6); the material library (``MaterialLibrary``,
``default_library``, ``load_library``) and presets (``get_preset``).
"""
from inference.bmm import bmm_update, bmm_update_sequence
from inference.dirichlet import add_vision_evidence, class_probabilities, entropy
from inference.library import MaterialLibrary, default_library, load_library
from inference.normal_gamma import friction_mean, friction_pdf, friction_variance
from inference.presets import get_preset

__all__ = ["MaterialLibrary", "add_vision_evidence", "bmm_update", "bmm_update_sequence", "class_probabilities",
           "default_library", "entropy", "friction_mean", "friction_pdf", "friction_variance", "get_preset",
           "load_library"]
