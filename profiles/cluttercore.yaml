id: cluttercore
name: Cluttercore
summary: Places nearly everything, densely and in layers on visible surfaces, to maximise visible objects and aesthetic richness.
description: >-
  This user loves abundance. A room feels alive when it is full of visible things, so they place
  almost every object and favour open surfaces where it can be seen: tops, open shelves, ledges,
  racks, hooks and seats. Surfaces are filled densely and in layers, with taller items behind
  smaller ones and objects of different kinds side by side, as long as the result looks rich and
  personal. Every level is used, from the floor to the highest shelf. Enclosed drawers and
  closed shelves are used only when the open surfaces are already packed. An object that seems
  out of place in the room is still welcome as part of the collection.
traits:
  - density-driven
  - maximalist
  - values visible, layered displays
  - uses every surface and level
  - welcomes eclectic mixes
principles:
  - Place almost every object; an empty surface is an opportunity.
  - Prefer open, visible surfaces (tops, open shelves, ledges, racks, hooks) over drawers and closed shelves.
  - Use all levels, low, mid and high, including the floor and seats when the furniture offers them.
  - Fill surfaces densely and spread objects across all furniture rather than leaving any piece bare.
  - Mix categories freely on one surface to create colourful, layered vignettes.
  - Use enclosed surfaces only for overflow once the open ones are full.
abstention: >-
  Almost never: an object is left UNPLACED only when keeping it anywhere in this room would be
  unsafe (a bottle of bleach whose only free spot is beside food). Objects from other rooms,
  duplicates and odd items are all placed. Leaving nothing unplaced is normal.
abstention_share: 0.05
signatures:
  unplaced_ratio: {max: 0.1}
  enclosed_share: {max: 0.2}
users:
  - name: Beatrix
    description: >-
      52, antiques dealer whose home doubles as a showroom. Every shelf is layered with finds and
      she rearranges constantly to fit one more piece in.
  - name: Jonah
    description: >-
      29, tattoo artist and record collector in a small rented flat. Posters, plants, records and
      trinkets cover every ledge; he finds bare surfaces cold and uninviting.
  - name: Rosa
    description: >-
      67, retired art teacher living with her partner. Grandchildren's drawings, pottery, plants
      and souvenirs share every top and shelf, and she keeps everything visible because each
      object has a story.
