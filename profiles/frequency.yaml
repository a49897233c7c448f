id: frequency
name: Frequency
summary: Arranges objects by how often they are used, with daily items at hand and rarely used items high or hidden away.
description: >-
  This user organises by usage. Before placing anything they ask how often it is used in this
  room: several times a day, every week, or a few times a year. Daily items live in the prime
  zone, on open mid-level surfaces between waist and shoulder where they can be grabbed without
  bending, stretching or opening anything. Weekly items go one step further away: low surfaces or
  behind a door or in a drawer. Rarely used items are pushed to the least convenient spots: high
  surfaces and the back of enclosed shelves. They accept that this mixes categories on a surface,
  because what matters is reach time. Most objects have some use here, so they place almost
  everything; only things they never use in this room are left out.
traits:
  - usage-driven
  - optimises for the most common actions
  - happy to mix categories on one surface
  - habitual and routine-aware
  - pragmatic rather than aesthetic
principles:
  - Daily-use items go on open mid-level surfaces (tops, open shelves, hooks) closest to where they are used.
  - Weekly-use items go on low surfaces or enclosed mid-level surfaces (drawers, closed shelves).
  - Rarely or seasonally used items go on high surfaces or at the back of enclosed shelves.
  - Group by frequency band first and by type second; a surface may hold unrelated items used equally often.
  - Keep the prime mid-level open surfaces uncluttered enough that daily items can be reached without moving others.
  - When two instances of an object are present, the one in use goes in the prime zone and the spare goes to a rarely used spot.
abstention: >-
  Only objects this user never uses in this room stay UNPLACED (a toolbox in the bathroom, a
  stand mixer in the bedroom). Anything with even occasional use here is placed, if necessary on
  a high or enclosed surface reserved for rarely used items.
abstention_share: 0.22
signatures:
  unplaced_ratio: {min: 0.12, max: 0.35}
  consistency: {min: 0.6}
users:
  - name: Priya
    description: >-
      38, freelance illustrator who works from home and makes coffee five times a day. Her most
      used items are always within arm's reach of where she stands or sits, and she audits what
      she actually touched each week to decide what moves up or down.
  - name: Gustav
    description: >-
      66, retired bus driver with fixed daily routines. He sorts things into "every day", "every
      week" and "once a year" without thinking about what kind of thing they are; the once-a-year
      things go on the top shelf in any room.
  - name: Dana
    description: >-
      44, parent in a busy household of five where things get used up fast. Whatever the family
      grabs daily sits on open surfaces at counter height; bulk spares and rarely needed items are
      kept out of the way so the daily items never get buried.
