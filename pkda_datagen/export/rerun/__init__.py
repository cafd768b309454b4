"""One Rerun ``.rrd`` recording per manifest entry, for visual QA.

:func:`write_recording` replays an :class:`~pkda_datagen.records.Episode` in
its scene's MuJoCo model and writes, on a timeline ``time`` (seconds, ``duration``).
The modules: :mod:`.geometry` (the scene's geoms and body frames), :mod:`.frames`
(per-step object, fingertips, contacts, errors and hold), :mod:`.verdict`
(intentions, the Verdict document, the last log line), :mod:`.recording`
(:func:`write_recording`, which puts them together).  The entities:

- ``world/bodies/<body>``: a ``Transform3D`` per step (world pose from
  ``mj_kinematics`` on ``episode.sim_qpos[t]``), under which every visible geom
  of that body is logged once, statically, as a ``Mesh3D`` in the body frame.
  Mesh geoms use ``model.mesh_vert``/``mesh_face``; planes, spheres, capsules,
  ellipsoids, cylinders and boxes are triangulated here. A geom is visible when
  its alpha is > 0 and its group is in ``geom_groups`` (MuJoCo's viewer shows
  groups 0, 1, 2 by default; Allegro puts collision geoms in group 3); in a
  body that has visual-only geoms (``contype == conaffinity == 0``) only those
  are drawn (LEAP keeps collision boxes in group 0).
  Height fields and SDF geoms are skipped. An infinite plane is drawn 2 m wide.
- ``world/object_sim`` and ``world/object_ref``: simulated and reference object
  pose as transforms with axes; the scene's object body (or, for a bare model,
  ``object_body`` or the free body whose position follows
  ``episode.object_pos_world``) has a translucent copy of its geoms riding on
  ``world/object_ref``. ``world/object_offset``: a line from the reference to
  the simulated object origin.
- ``world/fingertips/human`` (orange) and ``world/fingertips/robot`` (blue)
  points, ``world/fingertips/error`` lines between them; ``world/contacts``:
  the hand-object contact points of each step; ``world/human_contacts``: the
  demonstration's contacts when given (``(N, 3)`` static or ``(S, N, 3)`` per
  step, world metres).
- ``errors/fingertip_mm/<finger>``, ``errors/object_pos_m``,
  ``errors/object_rot_deg``: per-step errors as ``Scalars``.
- ``intentions/human`` and ``intentions/robot``: the label of every TSR window
  as ``Scalars`` at the window's middle, windowed as the judge did it (the
  verdict's TSR rate and ``metrics.tsr_window``/``tsr_step``; see
  :func:`intention_series`); the collapsed sequences the DTW compares are in
  the ``verdict`` document.
- ``verdict``: the Verdict as a Markdown ``TextDocument``; ``log``: a
  ``TextLog`` line with the outcome and any failure reasons at the last step.

Quaternions are wxyz everywhere in the project; they are converted to Rerun's
xyzw only inside this module. Per-step data go through ``send_columns`` (one
call per entity), so a 300-step episode of ~60 bodies takes well under a second.
"""

from pkda_datagen.export.rerun.geometry import geom_mesh, visible_geoms_by_body, wxyz_to_xyzw
from pkda_datagen.export.rerun.recording import write_recording
from pkda_datagen.export.rerun.verdict import intention_series

__all__ = [
    "write_recording",
    "intention_series",
    "geom_mesh",
    "visible_geoms_by_body",
    "wxyz_to_xyzw",
]
