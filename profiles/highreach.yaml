id: highreach
name: HighReach
summary: Prefers high surfaces, keeping low surfaces and the floor clear, and uses mid level only when high places do not suit an object.
description: >-
  This user thinks vertically: the best place for an object is up high, above shoulder height,
  on top shelves, high racks, hooks and the tops of tall furniture. Low surfaces and the floor
  are kept as clear as possible, because bending is unpleasant for them or because small children
  and pets roam at that level. Mid-level surfaces are kept for items used during a task that
  cannot sensibly live up high, and for heavy items that would be unsafe to lift overhead. Low
  surfaces are a last resort for bulky objects only. When the high and mid surfaces are full,
  they would rather leave an object out than put it down low.
traits:
  - height-driven
  - thinks vertically
  - keeps floors and low surfaces clear
  - safety-conscious about what is within low reach
  - likes things out of the way but visible
principles:
  - Prefer high surfaces (top shelves, high racks, hooks, tops of tall furniture) for most objects.
  - Use mid-level surfaces for heavy items and for items needed at working height during a task.
  - Use low surfaces only for large or heavy objects that cannot go higher; keep the floor clear.
  - Prefer open high surfaces where items stay visible from below; use high enclosed shelves for small items.
  - Group items of one task on the same high surface above where the task is done.
  - Keep fragile, sharp and hazardous items high, never low.
abstention: >-
  An object stays UNPLACED when it is not needed in this room and the high and mid surfaces are
  needed for other things, or when the only free space left is low; small, light items are never
  put down low just to fit them in.
abstention_share: 0.3
signatures:
  unplaced_ratio: {min: 0.15, max: 0.45}
  high_share: {min: 0.45, vs_others: above}
  low_share: {max: 0.1}
users:
  - name: Marcus
    description: >-
      39, volleyball coach just over two metres tall who dislikes bending down. He uses the top of
      every piece of furniture as his main storage and keeps lower shelves nearly empty.
  - name: Ada
    description: >-
      34, parent of a crawling toddler and owner of a curious puppy. Everything breakable, small
      or interesting is stored up high, and the low level of each room is kept clear.
  - name: Lorenzo
    description: >-
      68, retired chef used to overhead racks and shelves in professional kitchens. He hangs and
      shelves things above the work area so the counters and lower storage stay free.
