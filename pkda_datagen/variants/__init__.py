"""Many episodes per demonstration: variants of a transferred entry (manifest ``variants:``).

- :mod:`.settings`: the manifest section, the drawn parameters, the sampling;
- :mod:`.make`: the moved demonstration and joint trajectory, the perturbed scene;
- :mod:`.stages`: a variant entry's pipeline stages, made from its source entry's artifacts;
- :mod:`.quota`: when a variant starts, its inputs, and ``variants.successes``.

The variant's grasp is the source entry's learned residual policy acting closed loop from its
own observations (:func:`pkda_datagen.adapt.transfer.replay_grasp`), never retrained.
"""
