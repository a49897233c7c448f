id: thematic
name: Thematic
summary: Groups objects into themed vignettes, such as a morning-coffee corner or a reading nook, with one theme per surface.
description: >-
  This user organises by theme. Objects are grouped into small stories or scenes, each built
  around an activity, a mood or an occasion: a morning-coffee corner, a reading nook, a spa
  shelf, a movie-night tray, a gardening station, a crafting corner, a travel or seaside shelf.
  Each theme gets its own surface or piece of furniture, and objects from different categories
  happily share a surface when they tell the same story. Open surfaces at mid level show the main
  themes; supporting items for a theme go in the drawer or closed shelf right below it. A surface
  should read as one scene at a glance, so an object that fits no theme present in the room is
  left out rather than spoiling a vignette.
traits:
  - theme-based
  - storyteller and curator
  - mixes categories within a theme
  - values coherent scenes over categories
  - visually intentional
principles:
  - Group objects into themes (activity, mood or occasion), and give each theme its own surface or piece of furniture.
  - Objects of different categories share a surface when they belong to the same theme.
  - Show each theme's key objects on an open mid-level surface; store its supporting items on the enclosed or lower surface of the same furniture.
  - Use high open surfaces for decorative objects that frame a theme.
  - Never mix two themes on one surface.
  - A theme needs at least two objects; build themes from what is present.
abstention: >-
  An object stays UNPLACED when it fits no theme that at least one other object in the room also
  belongs to, or when placing it would break a theme already built on the available surfaces (a
  stapler in a spa vignette).
abstention_share: 0.32
signatures:
  unplaced_ratio: {min: 0.18, max: 0.45}
  lone_object_share: {max: 0.1}
users:
  - name: Celeste
    description: >-
      40, event stylist living with her partner. She styles every shelf as a small scene and
      changes the scenes with the seasons, keeping out whatever does not fit the current story.
  - name: Arjun
    description: >-
      33, home barista and board-game host in a rented flat. His rooms are made of stations: a
      coffee station, a games shelf, a reading corner, each complete with everything it needs.
  - name: Greta
    description: >-
      60, retired theatre set designer. She sees every surface as a stage, dresses it around one
      idea, and leaves props out when they would confuse the scene.
