"""Readers for SMPL-family subjects: pose-estimator output and the paper's datasets (docs/data-format.md).

Importing this package registers the readers in avatar.io.readers. Each retargets the dataset's SMPL,
SMPL-H or SMPL-X poses to the template (avatar.body.retarget), so it needs the subject's template rig,
passed by ingest_subject as option `template_rig`. Sits above avatar.io, avatar.body and avatar.synth
(the built-in motions of avatar.datasets.motions, which export and animate drive avatars with).

- smpl_video: a video or image folder + GVHMR's hmr4d_results.pt, or an SMPL npz / AMASS-style npz.
- vid2avatar: the Vid2Avatar preprocessed layout (SynWild, NeuMan, MonoPerfCap).
- instant_avatar: PeopleSnapshot / NeuMan as InstantAvatar preprocesses them.
- dna_rendering: DNA-Rendering .smc files (HDF5), one camera per frame by a seeded draw.
"""

from avatar.datasets import dna_rendering, instant_avatar, smpl_video, vid2avatar  # noqa: F401  (register)

# Readers that need option template_rig (the workflow makes build_template an input of their ingest).
RETARGETING_READERS = frozenset({"smpl_video", "vid2avatar", "instant_avatar", "dna_rendering"})
