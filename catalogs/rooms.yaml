# APOR room rules. Every environment holds 3-6 pieces whose types are in `allowed`, with at least
# one type of each `required` group. Types refer to furniture.yaml; types may be shared by rooms.
rooms:
  - room: kitchen
    allowed: [counter, upper_cabinet, base_cabinet, refrigerator, kitchen_island, tall_cabinet, wall_shelf]
    required:
      - [counter]
      - [upper_cabinet, base_cabinet, tall_cabinet]
      - [refrigerator]
    min_pieces: 3
    max_pieces: 6
  - room: bathroom
    allowed: [shower, bathtub, vanity, medicine_cabinet, wall_shelf, tall_cabinet, base_cabinet]
    required:
      - [shower, bathtub]
      - [vanity]
    min_pieces: 3
    max_pieces: 6
  - room: living_room
    allowed: [sofa, coffee_table, tv_stand, bookshelf, side_table, wall_shelf, tall_cabinet]
    required:
      - [sofa]
      - [bookshelf, wall_shelf, tv_stand]
    min_pieces: 3
    max_pieces: 6
  - room: bedroom
    allowed: [bed, side_table, dresser, wardrobe, bookshelf, wall_shelf, desk]
    required:
      - [bed]
      - [dresser, wardrobe]
    min_pieces: 3
    max_pieces: 6
  - room: office
    allowed: [desk, filing_cabinet, bookshelf, wall_shelf, side_table, tall_cabinet, sofa]
    required:
      - [desk]
      - [bookshelf, filing_cabinet, tall_cabinet, wall_shelf]
    min_pieces: 3
    max_pieces: 6
