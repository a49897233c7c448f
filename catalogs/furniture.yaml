# APOR furniture catalog: 21 types, up to three variants each (a, b, c), 60 pieces.
# Descriptions and surface names describe physical form only (no functional bias: "drawer_2",
# never "cutlery drawer"). Surface fields: kind (top, open_shelf, closed_shelf, drawer,
# door_shelf, rack, inside, hook, ledge, seat, floor); level low (below knee, < ~0.6 m),
# mid (knee to shoulder, ~0.6-1.5 m), high (above shoulder, > ~1.5 m); enclosed = behind a
# door or inside a drawer (not visible from the room).
furniture:
  # ------------------------------------------------------------------ kitchen
  - type: counter
    variant: a
    description: Straight run of base units with a flat worktop, two side-by-side drawers under the worktop and a two-door cupboard below holding one interior shelf above its floor.
    surfaces:
      - {name: top, kind: top, level: mid, enclosed: false}
      - {name: drawer_1, kind: drawer, level: mid, enclosed: true}
      - {name: drawer_2, kind: drawer, level: mid, enclosed: true}
      - {name: shelf_1, kind: closed_shelf, level: low, enclosed: true}
      - {name: bottom, kind: closed_shelf, level: low, enclosed: true}
  - type: counter
    variant: b
    description: L-shaped corner run with a long worktop, a raised ledge along the back wall, a column of three stacked drawers and an open corner recess with a single shelf near the floor.
    surfaces:
      - {name: top, kind: top, level: mid, enclosed: false}
      - {name: ledge, kind: ledge, level: mid, enclosed: false}
      - {name: drawer_1, kind: drawer, level: mid, enclosed: true}
      - {name: drawer_2, kind: drawer, level: low, enclosed: true}
      - {name: drawer_3, kind: drawer, level: low, enclosed: true}
      - {name: shelf_1, kind: open_shelf, level: low, enclosed: false}
  - type: counter
    variant: c
    description: Short worktop run against a wall, with a narrow open shelf fixed to the wall above head height, one wide drawer under the worktop and an open lower bay fitted with a wire rack.
    surfaces:
      - {name: top, kind: top, level: mid, enclosed: false}
      - {name: shelf_1, kind: open_shelf, level: high, enclosed: false}
      - {name: drawer_1, kind: drawer, level: mid, enclosed: true}
      - {name: rack_1, kind: rack, level: low, enclosed: false}
  - type: upper_cabinet
    variant: a
    description: Wall-mounted cabinet with two hinged doors over three interior shelves, the lowest at shoulder height; its flat top sits just below the ceiling.
    surfaces:
      - {name: shelf_1, kind: closed_shelf, level: mid, enclosed: true}
      - {name: shelf_2, kind: closed_shelf, level: high, enclosed: true}
      - {name: shelf_3, kind: closed_shelf, level: high, enclosed: true}
      - {name: top, kind: top, level: high, enclosed: false}
  - type: upper_cabinet
    variant: b
    description: Open wall-mounted shelving unit without doors, three shelves stacked at increasing height from shoulder level upwards.
    surfaces:
      - {name: shelf_1, kind: open_shelf, level: mid, enclosed: false}
      - {name: shelf_2, kind: open_shelf, level: high, enclosed: false}
      - {name: shelf_3, kind: open_shelf, level: high, enclosed: false}
  - type: upper_cabinet
    variant: c
    description: Wide wall cabinet split into a two-door section with two shelves and an open side section of two cubbies, with a metal rail mounted along its underside.
    surfaces:
      - {name: shelf_1, kind: closed_shelf, level: mid, enclosed: true}
      - {name: shelf_2, kind: closed_shelf, level: high, enclosed: true}
      - {name: cubby_1, kind: open_shelf, level: mid, enclosed: false}
      - {name: cubby_2, kind: open_shelf, level: high, enclosed: false}
      - {name: rail_1, kind: rack, level: mid, enclosed: false}
  - type: base_cabinet
    variant: a
    description: Floor-standing cabinet with one drawer above a single-door cupboard holding one interior shelf above its floor; flat top at waist height.
    surfaces:
      - {name: top, kind: top, level: mid, enclosed: false}
      - {name: drawer_1, kind: drawer, level: mid, enclosed: true}
      - {name: shelf_1, kind: closed_shelf, level: low, enclosed: true}
      - {name: bottom, kind: closed_shelf, level: low, enclosed: true}
  - type: base_cabinet
    variant: b
    description: Floor-standing cabinet made only of drawers, four stacked drawers of increasing depth under a flat top at waist height.
    surfaces:
      - {name: top, kind: top, level: mid, enclosed: false}
      - {name: drawer_1, kind: drawer, level: mid, enclosed: true}
      - {name: drawer_2, kind: drawer, level: mid, enclosed: true}
      - {name: drawer_3, kind: drawer, level: low, enclosed: true}
      - {name: drawer_4, kind: drawer, level: low, enclosed: true}
  - type: base_cabinet
    variant: c
    description: Floor-standing corner cabinet with a two-door front, a rotating two-tier tray inside and a shallow rack on the inner face of one door; flat top at waist height.
    surfaces:
      - {name: top, kind: top, level: mid, enclosed: false}
      - {name: tray_1, kind: closed_shelf, level: low, enclosed: true}
      - {name: tray_2, kind: closed_shelf, level: low, enclosed: true}
      - {name: door_shelf_1, kind: door_shelf, level: low, enclosed: true}
  - type: refrigerator
    variant: a
    description: Tall two-door cooling unit with a small upper compartment and a larger lower compartment holding two shelves and a pull-out drawer; the lower door carries two door shelves; flat top above head height.
    surfaces:
      - {name: top, kind: top, level: high, enclosed: false}
      - {name: upper_inside, kind: inside, level: high, enclosed: true}
      - {name: shelf_1, kind: closed_shelf, level: mid, enclosed: true}
      - {name: shelf_2, kind: closed_shelf, level: mid, enclosed: true}
      - {name: drawer_1, kind: drawer, level: low, enclosed: true}
      - {name: door_shelf_1, kind: door_shelf, level: mid, enclosed: true}
      - {name: door_shelf_2, kind: door_shelf, level: low, enclosed: true}
  - type: refrigerator
    variant: b
    description: Tall single-door cooling unit with three interior shelves and three door shelves above a pull-out compartment at floor level; flat top above head height.
    surfaces:
      - {name: top, kind: top, level: high, enclosed: false}
      - {name: shelf_1, kind: closed_shelf, level: high, enclosed: true}
      - {name: shelf_2, kind: closed_shelf, level: mid, enclosed: true}
      - {name: shelf_3, kind: closed_shelf, level: mid, enclosed: true}
      - {name: door_shelf_1, kind: door_shelf, level: high, enclosed: true}
      - {name: door_shelf_2, kind: door_shelf, level: mid, enclosed: true}
      - {name: door_shelf_3, kind: door_shelf, level: mid, enclosed: true}
      - {name: drawer_1, kind: drawer, level: low, enclosed: true}
  - type: refrigerator
    variant: c
    description: Wide side-by-side cooling unit with two full-height doors; the left side holds three narrow shelves, the right side two wider shelves above a drawer, and each door carries one door shelf.
    surfaces:
      - {name: left_shelf_1, kind: closed_shelf, level: high, enclosed: true}
      - {name: left_shelf_2, kind: closed_shelf, level: mid, enclosed: true}
      - {name: left_shelf_3, kind: closed_shelf, level: low, enclosed: true}
      - {name: right_shelf_1, kind: closed_shelf, level: high, enclosed: true}
      - {name: right_shelf_2, kind: closed_shelf, level: mid, enclosed: true}
      - {name: right_drawer_1, kind: drawer, level: low, enclosed: true}
      - {name: left_door_shelf, kind: door_shelf, level: mid, enclosed: true}
      - {name: right_door_shelf, kind: door_shelf, level: mid, enclosed: true}
  - type: kitchen_island
    variant: a
    description: Free-standing block with a large flat top overhanging one side, two drawers under the top and an open shelf running along the base on the other side.
    surfaces:
      - {name: top, kind: top, level: mid, enclosed: false}
      - {name: drawer_1, kind: drawer, level: mid, enclosed: true}
      - {name: drawer_2, kind: drawer, level: mid, enclosed: true}
      - {name: shelf_1, kind: open_shelf, level: low, enclosed: false}
  - type: kitchen_island
    variant: b
    description: Free-standing block with a flat top, a two-door cupboard holding one shelf above its floor, an open end bay with two shelves and a metal rail along the other end.
    surfaces:
      - {name: top, kind: top, level: mid, enclosed: false}
      - {name: shelf_1, kind: closed_shelf, level: low, enclosed: true}
      - {name: bottom, kind: closed_shelf, level: low, enclosed: true}
      - {name: end_shelf_1, kind: open_shelf, level: mid, enclosed: false}
      - {name: end_shelf_2, kind: open_shelf, level: low, enclosed: false}
      - {name: rail_1, kind: rack, level: mid, enclosed: false}
  # ------------------------------------------------------------------ shared storage
  - type: tall_cabinet
    variant: a
    description: Tall narrow floor-standing cabinet with one full-height door over five interior shelves and a shallow rack on the inner face of the door; flat top above head height.
    surfaces:
      - {name: shelf_1, kind: closed_shelf, level: low, enclosed: true}
      - {name: shelf_2, kind: closed_shelf, level: mid, enclosed: true}
      - {name: shelf_3, kind: closed_shelf, level: mid, enclosed: true}
      - {name: shelf_4, kind: closed_shelf, level: high, enclosed: true}
      - {name: shelf_5, kind: closed_shelf, level: high, enclosed: true}
      - {name: door_shelf_1, kind: door_shelf, level: mid, enclosed: true}
      - {name: top, kind: top, level: high, enclosed: false}
  - type: tall_cabinet
    variant: b
    description: Tall floor-standing cabinet with an open middle section; two shelves behind a lower door, two open shelves in the middle and one shelf behind a small upper door; flat top above head height.
    surfaces:
      - {name: shelf_1, kind: closed_shelf, level: low, enclosed: true}
      - {name: shelf_2, kind: closed_shelf, level: low, enclosed: true}
      - {name: shelf_3, kind: open_shelf, level: mid, enclosed: false}
      - {name: shelf_4, kind: open_shelf, level: mid, enclosed: false}
      - {name: shelf_5, kind: closed_shelf, level: high, enclosed: true}
      - {name: top, kind: top, level: high, enclosed: false}
  - type: tall_cabinet
    variant: c
    description: Floor-to-ceiling cabinet with three pull-out drawers at the bottom and a two-door upper section holding two shelves; it reaches the ceiling, so it has no usable top.
    surfaces:
      - {name: drawer_1, kind: drawer, level: low, enclosed: true}
      - {name: drawer_2, kind: drawer, level: low, enclosed: true}
      - {name: drawer_3, kind: drawer, level: mid, enclosed: true}
      - {name: shelf_1, kind: closed_shelf, level: mid, enclosed: true}
      - {name: shelf_2, kind: closed_shelf, level: high, enclosed: true}
  - type: wall_shelf
    variant: a
    description: Single long plank shelf fixed to the wall above head height.
    surfaces:
      - {name: shelf_1, kind: open_shelf, level: high, enclosed: false}
  - type: wall_shelf
    variant: b
    description: Two-tier wall shelf, one tier at chest height and one above head height, with a row of hooks under the lower tier and a bar along its front edge.
    surfaces:
      - {name: shelf_1, kind: open_shelf, level: mid, enclosed: false}
      - {name: shelf_2, kind: open_shelf, level: high, enclosed: false}
      - {name: hook_1, kind: hook, level: mid, enclosed: false}
      - {name: rail_1, kind: rack, level: mid, enclosed: false}
  - type: wall_shelf
    variant: c
    description: Wall-mounted grid of four cubbies in two rows, the lower row closed by small hinged doors, the upper row open; flat top above head height.
    surfaces:
      - {name: cubby_1, kind: closed_shelf, level: mid, enclosed: true}
      - {name: cubby_2, kind: closed_shelf, level: mid, enclosed: true}
      - {name: cubby_3, kind: open_shelf, level: high, enclosed: false}
      - {name: cubby_4, kind: open_shelf, level: high, enclosed: false}
      - {name: top, kind: top, level: high, enclosed: false}
  # ------------------------------------------------------------------ bathroom
  - type: shower
    variant: a
    description: Open walk-in enclosure with a glass side panel, a tiled floor, a recessed wall niche at chest height and a two-tier wire basket hung from the overhead fixture.
    surfaces:
      - {name: floor, kind: floor, level: low, enclosed: false}
      - {name: niche_1, kind: open_shelf, level: mid, enclosed: false}
      - {name: rack_1, kind: rack, level: high, enclosed: false}
      - {name: rack_2, kind: rack, level: mid, enclosed: false}
  - type: shower
    variant: b
    description: Corner cubicle with a clear glass door, a floor tray, a corner unit of three triangular shelves at knee, chest and head height and a single hook high on the wall.
    surfaces:
      - {name: floor, kind: floor, level: low, enclosed: false}
      - {name: shelf_1, kind: open_shelf, level: low, enclosed: false}
      - {name: shelf_2, kind: open_shelf, level: mid, enclosed: false}
      - {name: shelf_3, kind: open_shelf, level: high, enclosed: false}
      - {name: hook_1, kind: hook, level: high, enclosed: false}
  - type: shower
    variant: c
    description: Rectangular stall behind a curtain with a built-in tiled bench along one wall, a long tiled ledge at waist height and a bar above head height with a wire basket suspended from it.
    surfaces:
      - {name: floor, kind: floor, level: low, enclosed: false}
      - {name: seat, kind: seat, level: low, enclosed: false}
      - {name: ledge, kind: ledge, level: mid, enclosed: false}
      - {name: rack_1, kind: rack, level: high, enclosed: false}
  - type: bathtub
    variant: a
    description: Freestanding tub with a rolled rim and a slatted tray bridging the rim across the middle.
    surfaces:
      - {name: inside, kind: inside, level: low, enclosed: false}
      - {name: rim, kind: ledge, level: low, enclosed: false}
      - {name: rack_1, kind: rack, level: low, enclosed: false}
  - type: bathtub
    variant: b
    description: Built-in alcove tub with a wide tiled deck along one side, two recessed wall niches above it (one at chest height, one above head height) and an overhead curtain rail.
    surfaces:
      - {name: inside, kind: inside, level: low, enclosed: false}
      - {name: deck, kind: ledge, level: low, enclosed: false}
      - {name: niche_1, kind: open_shelf, level: mid, enclosed: false}
      - {name: niche_2, kind: open_shelf, level: high, enclosed: false}
      - {name: rail_1, kind: rack, level: high, enclosed: false}
  - type: bathtub
    variant: c
    description: Built-in tub whose front panel opens as a small cupboard with one shelf, with a corner ledge at one end and a wire rack fixed to the wall above the taps.
    surfaces:
      - {name: inside, kind: inside, level: low, enclosed: false}
      - {name: ledge, kind: ledge, level: low, enclosed: false}
      - {name: shelf_1, kind: closed_shelf, level: low, enclosed: true}
      - {name: rack_1, kind: rack, level: mid, enclosed: false}
  - type: vanity
    variant: a
    description: Single-basin unit with a flat top around the basin, a narrow ledge under the wall mirror and a two-door cupboard below holding one shelf above its floor.
    surfaces:
      - {name: top, kind: top, level: mid, enclosed: false}
      - {name: ledge, kind: ledge, level: mid, enclosed: false}
      - {name: shelf_1, kind: closed_shelf, level: low, enclosed: true}
      - {name: bottom, kind: closed_shelf, level: low, enclosed: true}
  - type: vanity
    variant: b
    description: Wall-hung double-basin unit with a long top, two wide drawers stacked beneath it and an open shelf just above the floor.
    surfaces:
      - {name: top, kind: top, level: mid, enclosed: false}
      - {name: drawer_1, kind: drawer, level: mid, enclosed: true}
      - {name: drawer_2, kind: drawer, level: low, enclosed: true}
      - {name: shelf_1, kind: open_shelf, level: low, enclosed: false}
  - type: vanity
    variant: c
    description: Pedestal basin with a small surrounding top, an open side frame of two shelves and a narrow shelf mounted above the mirror.
    surfaces:
      - {name: top, kind: top, level: mid, enclosed: false}
      - {name: side_shelf_1, kind: open_shelf, level: mid, enclosed: false}
      - {name: side_shelf_2, kind: open_shelf, level: low, enclosed: false}
      - {name: upper_shelf, kind: open_shelf, level: high, enclosed: false}
  - type: medicine_cabinet
    variant: a
    description: Wall-mounted cabinet with a single mirrored door over three interior shelves, the lowest at chest height; flat top above head height.
    surfaces:
      - {name: shelf_1, kind: closed_shelf, level: mid, enclosed: true}
      - {name: shelf_2, kind: closed_shelf, level: high, enclosed: true}
      - {name: shelf_3, kind: closed_shelf, level: high, enclosed: true}
      - {name: top, kind: top, level: high, enclosed: false}
  - type: medicine_cabinet
    variant: b
    description: Wide wall-mounted cabinet with two mirrored doors over two interior shelves, a shallow rack on the inner face of each door and an open shelf along its underside.
    surfaces:
      - {name: shelf_1, kind: closed_shelf, level: mid, enclosed: true}
      - {name: shelf_2, kind: closed_shelf, level: high, enclosed: true}
      - {name: door_shelf_1, kind: door_shelf, level: mid, enclosed: true}
      - {name: door_shelf_2, kind: door_shelf, level: high, enclosed: true}
      - {name: bottom_shelf, kind: open_shelf, level: mid, enclosed: false}
  # ------------------------------------------------------------------ living room
  - type: sofa
    variant: a
    description: Three-seat upholstered sofa with low padded armrests and a flat-topped backrest.
    surfaces:
      - {name: seat, kind: seat, level: low, enclosed: false}
      - {name: arm_1, kind: ledge, level: low, enclosed: false}
      - {name: arm_2, kind: ledge, level: low, enclosed: false}
      - {name: backrest_top, kind: ledge, level: mid, enclosed: false}
  - type: sofa
    variant: b
    description: Two-seat sofa on a hollow base whose seat cushions lift to reveal an inner compartment, with a lidded box-shaped console between the two seats.
    surfaces:
      - {name: seat, kind: seat, level: low, enclosed: false}
      - {name: inside, kind: inside, level: low, enclosed: true}
      - {name: console_top, kind: top, level: low, enclosed: false}
      - {name: console_inside, kind: inside, level: low, enclosed: true}
  - type: sofa
    variant: c
    description: Corner sectional with a long extended seat at one end, wide flat armrests and an open shelf built into the outer side of one arm.
    surfaces:
      - {name: seat_1, kind: seat, level: low, enclosed: false}
      - {name: seat_2, kind: seat, level: low, enclosed: false}
      - {name: arm_1, kind: ledge, level: low, enclosed: false}
      - {name: arm_shelf, kind: open_shelf, level: low, enclosed: false}
  - type: coffee_table
    variant: a
    description: Low rectangular table with a solid top and a slatted open shelf underneath.
    surfaces:
      - {name: top, kind: top, level: low, enclosed: false}
      - {name: shelf_1, kind: open_shelf, level: low, enclosed: false}
  - type: coffee_table
    variant: b
    description: Low lift-top table whose top rises and slides forward, revealing an inner compartment, with a shallow drawer at each end.
    surfaces:
      - {name: top, kind: top, level: low, enclosed: false}
      - {name: inside, kind: inside, level: low, enclosed: true}
      - {name: drawer_1, kind: drawer, level: low, enclosed: true}
      - {name: drawer_2, kind: drawer, level: low, enclosed: true}
  - type: tv_stand
    variant: a
    description: Long low console with a flat top, two open compartments side by side and two drawers beneath them.
    surfaces:
      - {name: top, kind: top, level: low, enclosed: false}
      - {name: shelf_1, kind: open_shelf, level: low, enclosed: false}
      - {name: shelf_2, kind: open_shelf, level: low, enclosed: false}
      - {name: drawer_1, kind: drawer, level: low, enclosed: true}
      - {name: drawer_2, kind: drawer, level: low, enclosed: true}
  - type: tv_stand
    variant: b
    description: Low console with sliding doors over two compartments, and a glass shelf held above its top on two side posts at chest height.
    surfaces:
      - {name: top, kind: top, level: low, enclosed: false}
      - {name: shelf_1, kind: closed_shelf, level: low, enclosed: true}
      - {name: shelf_2, kind: closed_shelf, level: low, enclosed: true}
      - {name: upper_shelf, kind: open_shelf, level: mid, enclosed: false}
  - type: tv_stand
    variant: c
    description: Wall unit made of a low base with a flat top and two drawers, flanked by two tall open towers of two shelves each and joined by a bridge shelf above head height.
    surfaces:
      - {name: top, kind: top, level: low, enclosed: false}
      - {name: drawer_1, kind: drawer, level: low, enclosed: true}
      - {name: drawer_2, kind: drawer, level: low, enclosed: true}
      - {name: tower_1_shelf_1, kind: open_shelf, level: mid, enclosed: false}
      - {name: tower_1_shelf_2, kind: open_shelf, level: high, enclosed: false}
      - {name: tower_2_shelf_1, kind: open_shelf, level: mid, enclosed: false}
      - {name: tower_2_shelf_2, kind: open_shelf, level: high, enclosed: false}
      - {name: bridge_shelf, kind: open_shelf, level: high, enclosed: false}
  - type: bookshelf
    variant: a
    description: Tall open shelving unit with five fixed shelves from floor to above head height and a flat top.
    surfaces:
      - {name: shelf_1, kind: open_shelf, level: low, enclosed: false}
      - {name: shelf_2, kind: open_shelf, level: low, enclosed: false}
      - {name: shelf_3, kind: open_shelf, level: mid, enclosed: false}
      - {name: shelf_4, kind: open_shelf, level: mid, enclosed: false}
      - {name: shelf_5, kind: open_shelf, level: high, enclosed: false}
      - {name: top, kind: top, level: high, enclosed: false}
  - type: bookshelf
    variant: b
    description: Waist-high open shelving unit with three shelves and a flat top.
    surfaces:
      - {name: shelf_1, kind: open_shelf, level: low, enclosed: false}
      - {name: shelf_2, kind: open_shelf, level: low, enclosed: false}
      - {name: shelf_3, kind: open_shelf, level: mid, enclosed: false}
      - {name: top, kind: top, level: mid, enclosed: false}
  - type: bookshelf
    variant: c
    description: Floor-to-ceiling shelving unit with two shelves behind lower doors and three open shelves above them.
    surfaces:
      - {name: shelf_1, kind: closed_shelf, level: low, enclosed: true}
      - {name: shelf_2, kind: closed_shelf, level: low, enclosed: true}
      - {name: shelf_3, kind: open_shelf, level: mid, enclosed: false}
      - {name: shelf_4, kind: open_shelf, level: mid, enclosed: false}
      - {name: shelf_5, kind: open_shelf, level: high, enclosed: false}
  - type: side_table
    variant: a
    description: Small round table on a central pedestal with a single top and a ring-shaped shelf near the floor.
    surfaces:
      - {name: top, kind: top, level: low, enclosed: false}
      - {name: shelf_1, kind: open_shelf, level: low, enclosed: false}
  - type: side_table
    variant: b
    description: Square table slightly above knee height with one drawer under the top and an open cubby below.
    surfaces:
      - {name: top, kind: top, level: mid, enclosed: false}
      - {name: drawer_1, kind: drawer, level: mid, enclosed: true}
      - {name: shelf_1, kind: open_shelf, level: low, enclosed: false}
  - type: side_table
    variant: c
    description: Small cabinet-style table with a flat top, two drawers and a lower compartment behind a door.
    surfaces:
      - {name: top, kind: top, level: mid, enclosed: false}
      - {name: drawer_1, kind: drawer, level: mid, enclosed: true}
      - {name: drawer_2, kind: drawer, level: low, enclosed: true}
      - {name: shelf_1, kind: closed_shelf, level: low, enclosed: true}
  # ------------------------------------------------------------------ bedroom
  - type: bed
    variant: a
    description: Low platform bed with a wide mattress surface and a narrow ledge along the top of the headboard.
    surfaces:
      - {name: top, kind: top, level: low, enclosed: false}
      - {name: headboard_ledge, kind: ledge, level: mid, enclosed: false}
  - type: bed
    variant: b
    description: Standard-height bed on a frame with two drawers in the base along one side.
    surfaces:
      - {name: top, kind: top, level: low, enclosed: false}
      - {name: drawer_1, kind: drawer, level: low, enclosed: true}
      - {name: drawer_2, kind: drawer, level: low, enclosed: true}
  - type: bed
    variant: c
    description: Tall bed with a headboard of three open cubbies and a flat shelf across its top edge, on a lifting base with an inner compartment.
    surfaces:
      - {name: top, kind: top, level: mid, enclosed: false}
      - {name: cubby_1, kind: open_shelf, level: mid, enclosed: false}
      - {name: cubby_2, kind: open_shelf, level: mid, enclosed: false}
      - {name: cubby_3, kind: open_shelf, level: mid, enclosed: false}
      - {name: headboard_top, kind: top, level: mid, enclosed: false}
      - {name: inside, kind: inside, level: low, enclosed: true}
  - type: dresser
    variant: a
    description: Low wide chest of six drawers in two columns of three, with a flat top at waist height.
    surfaces:
      - {name: top, kind: top, level: mid, enclosed: false}
      - {name: drawer_1, kind: drawer, level: mid, enclosed: true}
      - {name: drawer_2, kind: drawer, level: mid, enclosed: true}
      - {name: drawer_3, kind: drawer, level: low, enclosed: true}
      - {name: drawer_4, kind: drawer, level: low, enclosed: true}
      - {name: drawer_5, kind: drawer, level: low, enclosed: true}
      - {name: drawer_6, kind: drawer, level: low, enclosed: true}
  - type: dresser
    variant: b
    description: Tall narrow chest of five stacked drawers with a flat top slightly above shoulder height.
    surfaces:
      - {name: top, kind: top, level: high, enclosed: false}
      - {name: drawer_1, kind: drawer, level: mid, enclosed: true}
      - {name: drawer_2, kind: drawer, level: mid, enclosed: true}
      - {name: drawer_3, kind: drawer, level: mid, enclosed: true}
      - {name: drawer_4, kind: drawer, level: low, enclosed: true}
      - {name: drawer_5, kind: drawer, level: low, enclosed: true}
  - type: dresser
    variant: c
    description: Three-drawer chest with a flat top and an upright mirror frame fixed to its back, carrying a small shelf along the frame's upper edge.
    surfaces:
      - {name: top, kind: top, level: mid, enclosed: false}
      - {name: mirror_shelf, kind: open_shelf, level: high, enclosed: false}
      - {name: drawer_1, kind: drawer, level: mid, enclosed: true}
      - {name: drawer_2, kind: drawer, level: low, enclosed: true}
      - {name: drawer_3, kind: drawer, level: low, enclosed: true}
  - type: wardrobe
    variant: a
    description: Two-door wardrobe with a full-width rail across its tall main space, a shelf above the rail, the floor of the main space and a flat top above head height.
    surfaces:
      - {name: rail_1, kind: rack, level: mid, enclosed: true}
      - {name: shelf_1, kind: closed_shelf, level: high, enclosed: true}
      - {name: floor, kind: floor, level: low, enclosed: true}
      - {name: top, kind: top, level: high, enclosed: false}
  - type: wardrobe
    variant: b
    description: Three-door wardrobe with a tall section (a rail above its floor) beside a section of three shelves stacked above two drawers.
    surfaces:
      - {name: rail_1, kind: rack, level: mid, enclosed: true}
      - {name: floor, kind: floor, level: low, enclosed: true}
      - {name: shelf_1, kind: closed_shelf, level: mid, enclosed: true}
      - {name: shelf_2, kind: closed_shelf, level: mid, enclosed: true}
      - {name: shelf_3, kind: closed_shelf, level: high, enclosed: true}
      - {name: drawer_1, kind: drawer, level: low, enclosed: true}
      - {name: drawer_2, kind: drawer, level: low, enclosed: true}
  - type: wardrobe
    variant: c
    description: Open wardrobe frame without doors, with a rail, a shelf above the rail, a row of hooks on one side post and an open shelf at the base.
    surfaces:
      - {name: rail_1, kind: rack, level: mid, enclosed: false}
      - {name: shelf_1, kind: open_shelf, level: high, enclosed: false}
      - {name: hook_1, kind: hook, level: mid, enclosed: false}
      - {name: shelf_2, kind: open_shelf, level: low, enclosed: false}
  # ------------------------------------------------------------------ office
  - type: desk
    variant: a
    description: Plain four-legged desk with a flat top and a single shallow drawer under the top.
    surfaces:
      - {name: top, kind: top, level: mid, enclosed: false}
      - {name: drawer_1, kind: drawer, level: mid, enclosed: true}
  - type: desk
    variant: b
    description: Pedestal desk with a flat top, a column of three drawers on one side and a raised open shelf across the back of the top.
    surfaces:
      - {name: top, kind: top, level: mid, enclosed: false}
      - {name: riser_shelf, kind: open_shelf, level: mid, enclosed: false}
      - {name: drawer_1, kind: drawer, level: mid, enclosed: true}
      - {name: drawer_2, kind: drawer, level: low, enclosed: true}
      - {name: drawer_3, kind: drawer, level: low, enclosed: true}
  - type: desk
    variant: c
    description: Desk with two drawers under its top and an upper hutch made of an open shelf, a small two-door cupboard above it and a flat hutch top above head height.
    surfaces:
      - {name: top, kind: top, level: mid, enclosed: false}
      - {name: drawer_1, kind: drawer, level: mid, enclosed: true}
      - {name: drawer_2, kind: drawer, level: mid, enclosed: true}
      - {name: hutch_shelf, kind: open_shelf, level: mid, enclosed: false}
      - {name: hutch_cupboard, kind: closed_shelf, level: high, enclosed: true}
      - {name: hutch_top, kind: top, level: high, enclosed: false}
  - type: filing_cabinet
    variant: a
    description: Low two-drawer cabinet on casters, small enough to slide under a desk, with a flat top.
    surfaces:
      - {name: top, kind: top, level: low, enclosed: false}
      - {name: drawer_1, kind: drawer, level: low, enclosed: true}
      - {name: drawer_2, kind: drawer, level: low, enclosed: true}
  - type: filing_cabinet
    variant: b
    description: Vertical cabinet of four deep stacked drawers with a flat top at chest height.
    surfaces:
      - {name: top, kind: top, level: mid, enclosed: false}
      - {name: drawer_1, kind: drawer, level: mid, enclosed: true}
      - {name: drawer_2, kind: drawer, level: mid, enclosed: true}
      - {name: drawer_3, kind: drawer, level: low, enclosed: true}
      - {name: drawer_4, kind: drawer, level: low, enclosed: true}
  - type: filing_cabinet
    variant: c
    description: Tall lateral cabinet with three wide drawers at the bottom, an open shelf above them and a flat top above shoulder height.
    surfaces:
      - {name: drawer_1, kind: drawer, level: low, enclosed: true}
      - {name: drawer_2, kind: drawer, level: low, enclosed: true}
      - {name: drawer_3, kind: drawer, level: mid, enclosed: true}
      - {name: shelf_1, kind: open_shelf, level: mid, enclosed: false}
      - {name: top, kind: top, level: high, enclosed: false}
