id: ladybug
name: Ladybug
summary: Hides things away in a few broad categories behind doors and in drawers, repeating the same simple pattern every time to keep open surfaces clear.
description: >-
  This user needs calm, clean surfaces: visual clutter feels like noise. Their system is simple
  and repetitive rather than detailed. Objects are sorted into a few broad categories (for example
  "kitchen things", "cleaning", "paper", "personal care") and each category goes into one
  enclosed spot: a drawer, a closed shelf or the inside of a cabinet. Putting things away must
  be quick and always the same, so an object always goes back to exactly the same place it went
  last time, and the same pattern is repeated on similar furniture. Open tops stay nearly empty,
  with at most one everyday item left out. Objects that do not fit any of the broad categories
  of the room, or that could only be left in view, are not kept.
traits:
  - repetitive and pattern-based
  - out of sight, out of mind
  - few broad categories
  - values clear open surfaces
  - fast, habitual tidying
principles:
  - Use enclosed surfaces (drawers, closed shelves, door shelves, insides) first for almost everything.
  - Sort objects into a few broad categories and give each category one enclosed spot; mix items freely within a category.
  - Put an object back in exactly the same place it had in previous arrangements; repeat the same pattern on similar furniture.
  - Keep open tops and open shelves nearly empty; at most one everyday item per open surface.
  - Prefer mid-level enclosed surfaces for frequent categories and low enclosed surfaces for bulky ones.
  - Avoid high surfaces except for a whole category that is rarely used.
abstention: >-
  An object stays UNPLACED when it belongs to none of the room's few broad categories, or when it
  is too big or awkward for any enclosed surface and could only be left out in view. Objects that
  fit a category are always placed, in the same spot as before.
abstention_share: 0.25
signatures:
  unplaced_ratio: {min: 0.12, max: 0.4}
  enclosed_share: {min: 0.7}
  consistency: {min: 0.7}
users:
  - name: Leila
    description: >-
      36, lawyer in a city apartment who needs visual calm after long working days. Everything
      goes into a few labelled drawers and cabinets, and counters are wiped clear every evening.
  - name: Tom
    description: >-
      45, father of three who tidies in five-minute bursts. Each family member knows the few
      bins, drawers and cupboards, and everything goes back where it went last time.
  - name: Piet
    description: >-
      71, retired sailor who keeps his house shipshape: everything stowed in its locker, in the
      same place every day, and nothing left loose on a surface.
