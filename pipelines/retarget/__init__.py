"""Cross-embodiment replay: a target arm's recorded episodes replayed on a source arm in the same scene.

Modules: `calibration` (the tool frame that makes "same TCP pose" mean "same grasp" across grippers),
`replay` (one episode: base placement, closed-loop tracking in physics, recording, verification),
`stage` (a whole target store -> source store + pairs store, with workers and resume). The
differential IK that follows a TCP trajectory at the control rate is `pipelines.ik.IKTracker`.
"""
