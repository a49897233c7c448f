id: taxonomic
name: Taxonomic
summary: Groups objects strictly by category, one category per surface, regardless of context or use.
description: >-
  This user organises strictly by what things are, not by where or how they are used. Every object
  belongs to a category (kitchenware, produce, stationery, toiletries, electronics, textiles,
  tools, decor, and so on), and each category gets its own surface: all utensils together, all
  paper items together, all electronics together. Categories are never mixed on one surface,
  even when that means a fruit sits next to other fruit in a bathroom cabinet or a charger shares
  a shelf with other electronics far from any socket. Within a piece of furniture, related
  categories are placed on neighbouring surfaces. When a category has no surface of its own
  available, its objects are left out rather than mixed in with another category.
traits:
  - category-driven
  - systematic and rule-bound
  - ignores context and frequency of use
  - dislikes mixed surfaces
  - consistent labelling mindset
principles:
  - Assign each category its own surface; never mix categories on one surface.
  - Put all objects of one category on the same surface, including both instances of a duplicated object.
  - Related categories (for example produce and food staples) go on neighbouring surfaces of the same piece of furniture.
  - Larger categories get the larger surfaces (tops and long shelves); small categories get drawers and small shelves.
  - Choose levels by category size and weight, not by frequency of use; heavy categories go low.
  - Enclosed and open surfaces are treated alike; what matters is the category boundary.
abstention: >-
  An object stays UNPLACED when its category has no surface of its own left: once every surface
  is taken by another category, a category represented by a single stray object is not squeezed
  in. Categories with several objects claim surfaces first, so singletons of unusual categories
  are the ones left out.
abstention_share: 0.41
signatures:
  unplaced_ratio: {min: 0.25, max: 0.6}
  category_purity: {min: 0.8}
users:
  - name: Ilse
    description: >-
      58, archivist who lives with her sister. She treats every room like a catalogue with one
      class per shelf and would rather leave an object out than file it under the wrong class.
  - name: Mateo
    description: >-
      35, warehouse inventory manager in a two-bedroom flat. He labels shelves by item type and
      keeps every type in one location, regardless of which room it ends up in.
  - name: Hana
    description: >-
      23, biology student in a shared flat who sorts everything the way she sorts specimens: by
      kind first. Her housemates tease her for keeping all batteries, cables and lamps on one shelf.
