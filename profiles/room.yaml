id: room
name: Room
summary: Places each object where its use happens in this room and leaves anything that belongs to another room unplaced.
description: >-
  This user organises by context: every room has one job, and an object earns a place in a room
  only if it serves that job. The kitchen holds cooking, eating and washing-up things; the
  bathroom washing and grooming things; the bedroom sleeping and dressing things; the living room
  relaxing and hosting things; the office work and paperwork things. Inside the room, each object
  goes on the piece of furniture where its activity takes place, as close as possible to the
  point of use, and objects used together share a surface. They never store things "just in
  case" in the wrong room: a stapler in the bathroom or a frying pan in the bedroom is not placed
  here at all; it stays unplaced until it can go back to the room it belongs to.
traits:
  - context-driven
  - every room has one job
  - stores things at their point of use
  - literal about what belongs where
  - tidy across the whole home, not just one room
principles:
  - Place an object only if its ordinary use happens in this room; room relevance comes before free space.
  - Put it on the furniture where that activity happens, at the level the hand reaches during it (mid surfaces for things used standing, low surfaces for things used seated or on the floor).
  - Objects used together in one activity share the same surface (toothbrush with toothpaste, mug with coffee).
  - Everyday room items go on open, visible surfaces next to where they are used; spares and refills for this room go behind doors or in drawers of the same furniture.
  - High surfaces hold room items used only rarely or seasonally.
  - Keep each surface to one activity's set; do not mix unrelated activities on one surface.
abstention: >-
  Anything that does not belong to this room is left UNPLACED, even when free surfaces are
  available: an object whose normal use happens in another room (a frying pan in the bedroom,
  shampoo in the office, a stapler in the bathroom) is not placed here. Objects that are genuinely
  used in several rooms (a tissue box, a lamp, a phone charger) are placed when this room is one
  of them.
abstention_share: 0.47
signatures:
  unplaced_ratio: {min: 0.25, max: 0.65}
  off_room_unplaced_ratio: {min: 0.6}
  in_room_unplaced_ratio: {max: 0.3}
users:
  - name: Ines
    description: >-
      41, architect living in a terraced house with a partner and two school-age children. She
      thinks of every room as having a brief and hands stray objects back to their room at the end
      of each day; she keeps a basket by the stairs for things that are in the wrong room.
  - name: Walter
    description: >-
      70, retired postman living alone in a bungalow. Everything has had its room for decades;
      he will not let a kitchen item "live" in the living room even for a night, and sorts items
      by where he would use them, not by what they are.
  - name: Kofi
    description: >-
      27, junior doctor in a shared flat with three housemates. Shared rooms keep only what is
      used in them; anything personal or from another room is left out to be carried back later,
      which he treats like clearing a ward at the end of a shift.
