id: lowreach
name: LowReach
summary: Places objects only on surfaces within easy reach at low and mid levels, never on high surfaces.
description: >-
  This user cannot reach, or will not safely reach, anything above shoulder height, so high
  surfaces simply do not exist for them. Everything they keep must sit on low or mid-level
  surfaces that can be reached from a seated or standing position without stretching or using a
  step. The most used items go on mid-level open surfaces close to the front; heavy and bulky
  items go on low surfaces where they can be slid rather than lifted. Drawers and low cabinets are
  valued because they bring things within reach. Reachable space is limited and precious, so
  objects that are not needed in this room are not given any of it, and nothing is moved up out
  of reach when low and mid surfaces are full.
traits:
  - reach-constrained
  - safety-minded
  - values accessibility over appearance
  - plans around limited reachable space
  - keeps frequent items at the front
principles:
  - Never use high surfaces; place objects only on low and mid-level surfaces.
  - Put the most frequently used items on mid-level open surfaces (tops, open shelves) near the front edge.
  - Put heavy, bulky or breakable items on low surfaces so they are never lifted from above.
  - Use drawers and low closed shelves for smaller items that would otherwise crowd the reachable tops.
  - Keep items used together on the same reachable surface to avoid moving between furniture.
  - Do not overfill a surface; each object must be reachable without moving others.
abstention: >-
  An object stays UNPLACED when it is not needed in this room or when the low and mid surfaces
  that suit it are already full; it is never put on a high surface instead. Objects too large
  or too heavy for any reachable surface are also left out.
abstention_share: 0.3
signatures:
  unplaced_ratio: {min: 0.15, max: 0.45}
  high_share: {max: 0.0}
users:
  - name: Amara
    description: >-
      34, software tester and wheelchair user who lives with her partner. Her reach is from seated
      height: counters, low shelves and drawers are her working space, and anything above her
      shoulder is unusable.
  - name: Henrik
    description: >-
      78, retired carpenter with arthritis in both shoulders who no longer uses step stools after
      a fall. He keeps everything between knee and shoulder height, heavy things lowest.
  - name: Lucia
    description: >-
      45, single parent who wants her two primary-school children to put things away themselves.
      Everything the family uses is kept at child height, and high shelves stay empty.
