"""Addressee estimation: the XAE and IAE networks and their ablations, online 12.5 Hz inference with explanations,
and a training-free geometric estimator. The runtime module is in :mod:`.plugin`."""
