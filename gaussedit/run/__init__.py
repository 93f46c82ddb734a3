"""A run of gaussedit on one scene: its folder (file names, ``--out`` rules, cleaning, stale temporaries) and its
checkpoints (data, digest, save, load, resume).

* :mod:`gaussedit.run.folder`: what a run writes where; no dependency on the engine.
* :mod:`gaussedit.run.checkpoint`: one ``safetensors`` file per checkpoint, no pickle.
"""
