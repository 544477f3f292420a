"""The robust solver over cues (:mod:`.optimize`) and the joint fit of region, edge and point cues
(:mod:`.joint`)."""
