"""Operator guidance for the garment setup: where to grasp each category (paper, "Workspace Definition"
and "Results for Different Grasp Points")."""

from __future__ import annotations

# Categories and grasp points (the paper's first per category) are core.vocabulary's.


def grasp_label(point: str) -> str:
    """``bottom_centre_2layer`` -> ``bottom centre 2layer`` (what the operator reads)."""
    return point.replace("_", " ")


GUIDANCE: dict[str, str] = {
    "towel": "Grasp the centre of one short edge (the 'top'), jaws across the edge, about 2 cm in. "
             "The towel should hang symmetric, its far edge just above the table.",
    "tshirt": "Grasp the back collar at its centre (opposite the label side seam), back layer only, "
              "jaws vertical. The back collar gave the best coverage in the paper's grasp study; the "
              "other points are for repeating that study.",
    "longsleeve": "Grasp the back collar at its centre, back layer only. Check that neither sleeve is "
                  "twisted around the body before the first shake.",
    "dress": "Grasp the back collar at its centre, back layer only; for a long dress check that the hem "
             "clears the table at the reset pose.",
    "sweatpants": "Grasp the centre of the waistband's back side, one layer, so the legs hang together "
                  "and untwisted.",
    "jeans": "Grasp the centre of the waistband's back side (by the belt loop), one layer; jeans are "
             "heavy: check that the gripper holds at the reset pose before continuing.",
}
