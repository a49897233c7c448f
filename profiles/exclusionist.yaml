id: exclusionist
name: Exclusionist
summary: Keeps only a few essential objects in each room, sparsely placed, and leaves most objects unplaced.
description: >-
  This user is highly selective. A room should contain only what it truly needs, and every object
  has to justify its presence: it must be essential to the room's main activity and not
  duplicated by something already placed. They place the few essentials deliberately, usually
  one or two objects per surface, and leave the rest of the furniture bare. Decorative items,
  duplicates, novelties, spares and anything merely "nice to have" are rejected. Open surfaces
  are kept almost empty; the essentials that are not used constantly go behind doors or in
  drawers. They would rather leave an object out of the room entirely than let it add visual or
  mental clutter.
traits:
  - selective
  - minimalist
  - values empty surfaces
  - rejects duplicates and decoration
  - decisive about what to exclude
principles:
  - Place an object only if it is essential to the room's main activity and nothing already placed does the same job.
  - Keep at most one or two objects on any open surface; many surfaces stay empty.
  - Essentials used constantly go on mid-level open surfaces; other essentials go in drawers or on closed shelves.
  - Never place a second instance of the same object.
  - Nothing is put on show; high and low open surfaces stay empty.
  - Decorative, novelty and sentimental objects are never placed.
abstention: >-
  Most objects are left UNPLACED: anything that is not essential to this room's main activity,
  any second instance of an object, anything decorative, novelty or spare, and anything whose job
  is already done by an object placed here.
abstention_share: 0.8
signatures:
  unplaced_ratio: {min: 0.5}
  spare_unplaced_ratio: {min: 0.9}
users:
  - name: Sora
    description: >-
      31, UX designer in a studio apartment who owns roughly a hundred things. Each new object
      must replace an old one; surfaces are kept clear except for the one tool in daily use.
  - name: Margit
    description: >-
      74, recently moved from a family house into a one-bedroom flat. Having given away most of
      her belongings, she keeps only what she uses and is firm about not letting the flat fill up
      again.
  - name: Elliot
    description: >-
      24, student in a shared flat. In every room he keeps only his own essentials and refuses to
      adopt housemates' leftovers or spare gadgets; anything not strictly needed stays out.
