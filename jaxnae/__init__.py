"""jaxnae: NAE and NAE-DF (Yu et al., "Neural Motion Prediction for In-flight Uneven Object Catching") in JAX.

Nothing is imported here, so ``import jaxnae`` stays cheap: import the modules a job needs. For a model inside
your own jitted code: ``train.load_params`` (a shipped checkpoint, ``checkpoints/<model>/<Object>.npz``), then
``predictors`` (a whole observed throw) or ``online`` (one mocap frame at a time), ``jax.vmap`` for a batch.
The README's "The paper's Fig. 2 in the tree" maps every module to the paper. Units SI, y up.
"""
