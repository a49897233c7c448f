"""The paper's published figures and names, in one place (the card compares against them, the
score tables follow their order). Source: the APOLLO/APOR paper, Tables I and III."""

from __future__ import annotations

#: Table I, global statistics (as printed)
PAPER_GLOBAL: dict[str, str] = {
    "profiles": "10",
    "room_types": "5",
    "users_per_profile": "3",
    "users": "30",
    "furniture_catalog": "60",
    "furniture_per_env": "3–6",
    "environments": "150",
    "arrangements_per_env": "6",
    "arrangements": "900",
    "complexity": "[0, 1]",
    "object_vocabulary": "581",
    "objects_per_arrangement": "up to 20",
    "scenarios_clean": "3792",
    "scenarios_errors": "1992",
    "scenarios_total": "5784",
    "gt_unplaced_ratio": "0.17",
}
#: profile id -> (name, #clean scenarios, unp_ratio) in the paper's Table I
PAPER_PROFILES: dict[str, tuple[str, int, float]] = {
    "room": ("Room", 345, 0.41),
    "frequency": ("Frequency", 418, 0.19),
    "exclusionist": ("Exclusionist", 228, 0.72),
    "cluttercore": ("Cluttercore", 450, 0.03),
    "taxonomic": ("Taxonomic", 356, 0.35),
    "thematic": ("Thematic", 391, 0.27),
    "ladybug": ("Ladybug", 420, 0.21),
    "lowreach": ("LowReach", 400, 0.25),
    "highreach": ("HighReach", 399, 0.25),
    "efficient": ("Efficient", 385, 0.30),
}


#: Table III's column order and display names; profiles not in the paper follow, by id.
PROFILE_NAMES: dict[str, str] = {
    pid: PAPER_PROFILES[pid][0]
    for pid in ("room", "frequency", "exclusionist", "cluttercore", "taxonomic",
                "efficient", "thematic", "ladybug", "lowreach", "highreach")
}


#: How to cite the paper (its LaTeX names the title and authors; no venue or year is printed).
PAPER_BIBTEX = """@misc{collin_ayub_apollo,
  title        = {Abstention-Aware Personalized Object Rearrangement via Uncertainty-Guided {LLM} Assistance},
  author       = {Collin, Sam and Ayub, Ali},
  institution  = {Concordia University, Montreal, Canada},
  howpublished = {\\url{https://github.com/PaInt-Lab/APOLLO}},
  note         = {Introduces the APOLLO framework and the APOR benchmark}
}"""
