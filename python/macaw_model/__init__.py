"""macaw_model: read macaw (MACAW offline meta-RL) model files with numpy and act.

* :func:`load_model` reads ``model.safetensors`` (names and shapes checked against the
  layout of ``core/src/layout.rs``); ``model.meta_policy()`` materialises every policy layer's
  W* and b* (theta = W^wt z + b^wt, or a plain layer's W and b) and ``policy.act(obs)`` gives
  tanh of the policy mean, after the file's observation normalisation if it has one.
* ``model.adapted_policies(path)`` reads the adapted parameters that
  ``native conformance`` writes (:mod:`macaw_model.conformance`).
* :mod:`macaw_model.data` reads and writes the offline data files and
  :mod:`macaw_model.minari_export` converts them into Minari datasets.
"""

from .model import (
    MacawModel,
    Mlp,
    ModelFileError,
    Policy,
    load_model,
    materialise_layer,
)

__all__ = ["MacawModel", "Mlp", "ModelFileError", "Policy", "load_model", "materialise_layer"]
__version__ = "0.1.0"
