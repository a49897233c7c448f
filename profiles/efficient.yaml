id: efficient
name: Efficient
summary: Minimises steps and reaching by storing each useful object at its point of use and dropping anything without a task in the room.
description: >-
  This user organises for speed. Each object is placed to minimise the number of steps, reaches
  and opened doors needed to use it. Items are stored at the exact point of use, in the order they
  are used during a task, on mid-level surfaces whenever possible, so that a whole routine can be
  done from one spot. Tools for one task are kept together as a kit on one surface. Enclosed
  surfaces are used for items that can be grabbed blindly from a drawer; anything used with both
  hands stays on an open top. Objects that have no task in this room, spare duplicates and
  single-purpose gadgets that slow things down are not given space.
traits:
  - efficiency-driven
  - minimises steps and reaching
  - task and workflow oriented
  - prefers one of each
  - values clear working surfaces
principles:
  - Place each object at the point where its task is performed, on the nearest surface to that spot.
  - Prefer mid-level surfaces; use low or high surfaces only for items needed rarely or too bulky for mid level.
  - Keep the tools of one task together as a kit on a single surface, in order of use.
  - Use shallow drawers for small items grabbed without looking; keep large or two-handed items on open tops.
  - Keep a clear work area on the main top of the room; do not fill it with stored items.
  - Keep one instance of each object; a second instance is a spare and is not kept in the room.
abstention: >-
  An object is left UNPLACED when it has no task in this room, when it is a second instance of an
  object already placed (a spare that would only add reach time), or when it is a single-purpose
  gadget whose job another placed object already does.
abstention_share: 0.35
signatures:
  unplaced_ratio: {min: 0.2, max: 0.5}
  mid_share: {min: 0.6}
  spare_unplaced_ratio: {min: 0.8}
users:
  - name: Rina
    description: >-
      39, night-shift nurse who lives alone. She wants every routine to run half-asleep: each item
      sits exactly where her hand goes for it, and spares are kept in a store cupboard elsewhere.
  - name: Bruno
    description: >-
      63, retired industrial engineer who applies motion studies to his house. He counts steps in
      the kitchen and moves anything that makes him walk or bend twice.
  - name: Aiko
    description: >-
      28, software developer in a small flat who has optimised her morning routine to twenty
      minutes. She keeps one of everything and puts each kit where its task starts.
