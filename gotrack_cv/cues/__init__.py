"""Cues of the robust pose fit, one per file behind one interface (:mod:`.base`): the region cue
(colour statistics along contour normals), the edge cue, the points cue, and the sparse viewpoint
model they sample contours from."""
