# The 62 pickupable object types of AI2-THOR's iTHOR scenes (reference/ithor_pickupable_types.txt),
# in the order of that list. Names are the readable lowercase forms of the iTHOR type names
# (CD -> compact disc, TableTopDecor -> tabletop decor); their slugs are the object ids.
#
# Category vocabulary (snake_case, taxonomic; shared with objects_curated.yaml, reuse these values):
#   used here:
#     kitchenware           kitchen utensils, serving pieces and supplies (ladle, plate, salt shaker, foil)
#     cookware              pots, pans, kettles
#     cutlery               forks, knives, spoons
#     drinkware             cups, mugs, glasses, bottles
#     produce               fresh fruit and vegetables
#     food                  other food and drink (bread, eggs, packaged food, bottled drinks, wine)
#     cleaning_supplies     sponges, brushes, sprays, cloths, paper towel, plunger
#     toiletries            soap and personal hygiene (incl. toilet paper, tissues)
#     linen                 towels, pillows, bedding, textiles
#     footwear              shoes and boots
#     personal_accessories  watch, keys, cards, wallet, jewellery
#     electronics           devices, clocks, remotes
#     books_and_media       books, newspapers, magazines, discs
#     stationery            pens, pencils, writing and paper supplies
#     decor                 candles, statues, vases, ornaments
#     sports_equipment      balls, rackets, bats, weights
#     toys_and_games        toys, puzzles, games
#     plants_and_garden     plants, watering cans, gardening items
#     storage               boxes and general-purpose containers
#     furnishings           small movable furniture (footstool)
#   used only in objects_curated.yaml: appliances, clothing, cosmetics, craft_supplies, documents, laundry,
#     medicine, musical_instruments, office_supplies, outdoor_gear, pet_supplies, seasonal_decor,
#     spices_and_condiments, tools
#
# Profiles: room, frequency, exclusionist, cluttercore, taxonomic, efficient, thematic, ladybug,
# lowreach, highreach.
objects:
  - {name: alarm clock, category: electronics, color: black, rooms: [bedroom], profiles: [frequency, efficient], source: ithor, ithor_type: AlarmClock}
  - {name: aluminum foil, category: kitchenware, color: silver, rooms: [kitchen], profiles: [taxonomic, highreach], source: ithor, ithor_type: AluminumFoil}
  - {name: apple, category: produce, color: red, rooms: [kitchen], profiles: [room, taxonomic, ladybug], source: ithor, ithor_type: Apple}
  - {name: baseball bat, category: sports_equipment, color: light brown, rooms: [bedroom, living_room], profiles: [thematic, lowreach], source: ithor, ithor_type: BaseballBat}
  - {name: basketball, category: sports_equipment, color: orange, rooms: [bedroom, living_room], profiles: [thematic, ladybug, lowreach], source: ithor, ithor_type: BasketBall}
  - {name: book, category: books_and_media, color: dark blue, rooms: [living_room, office, bedroom], profiles: [taxonomic, cluttercore, highreach], source: ithor, ithor_type: Book}
  - {name: boots, category: footwear, color: brown, rooms: [bedroom], profiles: [room, lowreach], source: ithor, ithor_type: Boots}
  - {name: bottle, category: drinkware, color: clear, rooms: [kitchen], profiles: [frequency, efficient], source: ithor, ithor_type: Bottle}
  - {name: bowl, category: kitchenware, color: white, rooms: [kitchen], profiles: [taxonomic, frequency], source: ithor, ithor_type: Bowl}
  - {name: box, category: storage, color: brown, rooms: [office, bedroom, living_room], profiles: [exclusionist, efficient, highreach], source: ithor, ithor_type: Box}
  - {name: bread, category: food, color: golden brown, rooms: [kitchen], profiles: [room, frequency, thematic], source: ithor, ithor_type: Bread}
  - {name: butter knife, category: cutlery, color: silver, rooms: [kitchen], profiles: [taxonomic, thematic], source: ithor, ithor_type: ButterKnife}
  - {name: compact disc, category: books_and_media, color: silver, rooms: [living_room, office], profiles: [exclusionist, taxonomic, highreach], source: ithor, ithor_type: CD}
  - {name: candle, category: decor, color: white, rooms: [living_room, bedroom, bathroom], profiles: [cluttercore, thematic, highreach], source: ithor, ithor_type: Candle}
  - {name: cell phone, category: electronics, color: black, rooms: [bedroom, office, living_room], profiles: [frequency, efficient], source: ithor, ithor_type: CellPhone}
  - {name: cloth, category: cleaning_supplies, color: light blue, rooms: [kitchen, bathroom], profiles: [efficient, lowreach], source: ithor, ithor_type: Cloth}
  - {name: credit card, category: personal_accessories, color: blue, rooms: [office, bedroom, living_room], profiles: [frequency, exclusionist], source: ithor, ithor_type: CreditCard}
  - {name: cup, category: drinkware, color: white, rooms: [kitchen], profiles: [frequency, taxonomic, ladybug], source: ithor, ithor_type: Cup}
  - {name: dish sponge, category: cleaning_supplies, color: yellow, rooms: [kitchen], profiles: [room, efficient, ladybug], source: ithor, ithor_type: DishSponge}
  - {name: dumbbell, category: sports_equipment, color: black, rooms: [bedroom, living_room], profiles: [thematic, lowreach], source: ithor, ithor_type: Dumbbell}
  - {name: egg, category: food, color: white, rooms: [kitchen], profiles: [room, taxonomic], source: ithor, ithor_type: Egg}
  - {name: footstool, category: furnishings, color: beige, rooms: [bathroom, living_room, bedroom], profiles: [lowreach, highreach, cluttercore], source: ithor, ithor_type: Footstool}
  - {name: fork, category: cutlery, color: silver, rooms: [kitchen], profiles: [taxonomic, frequency], source: ithor, ithor_type: Fork}
  - {name: hand towel, category: linen, color: white, rooms: [bathroom, kitchen], profiles: [room, frequency], source: ithor, ithor_type: HandTowel}
  - {name: kettle, category: cookware, color: silver, rooms: [kitchen], profiles: [frequency, efficient, thematic], source: ithor, ithor_type: Kettle}
  - {name: key chain, category: personal_accessories, color: silver, rooms: [living_room, bedroom], profiles: [frequency, efficient, exclusionist], source: ithor, ithor_type: KeyChain}
  - {name: knife, category: cutlery, color: silver, rooms: [kitchen], profiles: [taxonomic, efficient, highreach], source: ithor, ithor_type: Knife}
  - {name: ladle, category: kitchenware, color: silver, rooms: [kitchen], profiles: [taxonomic, thematic], source: ithor, ithor_type: Ladle}
  - {name: laptop, category: electronics, color: gray, rooms: [office, bedroom, living_room], profiles: [room, frequency, efficient], source: ithor, ithor_type: Laptop}
  - {name: lettuce, category: produce, color: green, rooms: [kitchen], profiles: [room, taxonomic, ladybug], source: ithor, ithor_type: Lettuce}
  - {name: mug, category: drinkware, color: white, rooms: [kitchen, office], profiles: [frequency, cluttercore, thematic], source: ithor, ithor_type: Mug}
  - {name: newspaper, category: books_and_media, color: gray, rooms: [living_room, office], profiles: [exclusionist, cluttercore], source: ithor, ithor_type: Newspaper}
  - {name: pan, category: cookware, color: black, rooms: [kitchen], profiles: [taxonomic, efficient, lowreach], source: ithor, ithor_type: Pan}
  - {name: paper towel roll, category: cleaning_supplies, color: white, rooms: [kitchen], profiles: [room, efficient], source: ithor, ithor_type: PaperTowelRoll}
  - {name: pen, category: stationery, color: blue, rooms: [office], profiles: [taxonomic, efficient, frequency], source: ithor, ithor_type: Pen}
  - {name: pencil, category: stationery, color: yellow, rooms: [office], profiles: [taxonomic, ladybug], source: ithor, ithor_type: Pencil}
  - {name: pepper shaker, category: kitchenware, color: black, rooms: [kitchen], profiles: [thematic, ladybug], source: ithor, ithor_type: PepperShaker}
  - {name: pillow, category: linen, color: white, rooms: [bedroom, living_room], profiles: [room, cluttercore, ladybug], source: ithor, ithor_type: Pillow}
  - {name: plate, category: kitchenware, color: white, rooms: [kitchen], profiles: [taxonomic, frequency, highreach], source: ithor, ithor_type: Plate}
  - {name: plunger, category: cleaning_supplies, color: red, rooms: [bathroom], profiles: [room, exclusionist, lowreach], source: ithor, ithor_type: Plunger}
  - {name: pot, category: cookware, color: silver, rooms: [kitchen], profiles: [taxonomic, lowreach], source: ithor, ithor_type: Pot}
  - {name: potato, category: produce, color: brown, rooms: [kitchen], profiles: [room, taxonomic, lowreach], source: ithor, ithor_type: Potato}
  - {name: remote control, category: electronics, color: black, rooms: [living_room, bedroom], profiles: [room, frequency, efficient], source: ithor, ithor_type: RemoteControl}
  - {name: salt shaker, category: kitchenware, color: white, rooms: [kitchen], profiles: [thematic, ladybug], source: ithor, ithor_type: SaltShaker}
  - {name: scrub brush, category: cleaning_supplies, color: green, rooms: [bathroom, kitchen], profiles: [efficient, lowreach], source: ithor, ithor_type: ScrubBrush}
  - {name: soap bar, category: toiletries, color: white, rooms: [bathroom], profiles: [room, frequency], source: ithor, ithor_type: SoapBar}
  - {name: soap bottle, category: toiletries, color: blue, rooms: [bathroom, kitchen], profiles: [room, frequency, efficient], source: ithor, ithor_type: SoapBottle}
  - {name: spatula, category: kitchenware, color: black, rooms: [kitchen], profiles: [taxonomic, efficient], source: ithor, ithor_type: Spatula}
  - {name: spoon, category: cutlery, color: silver, rooms: [kitchen], profiles: [taxonomic, frequency], source: ithor, ithor_type: Spoon}
  - {name: spray bottle, category: cleaning_supplies, color: white, rooms: [bathroom, kitchen], profiles: [efficient, highreach], source: ithor, ithor_type: SprayBottle}
  - {name: statue, category: decor, color: bronze, rooms: [living_room, office], profiles: [exclusionist, cluttercore, thematic, highreach], source: ithor, ithor_type: Statue}
  - {name: tabletop decor, category: decor, color: gold, rooms: [living_room, bedroom], profiles: [exclusionist, cluttercore, thematic], source: ithor, ithor_type: TableTopDecor}
  - {name: teddy bear, category: toys_and_games, color: brown, rooms: [bedroom], profiles: [room, exclusionist, cluttercore], source: ithor, ithor_type: TeddyBear}
  - {name: tennis racket, category: sports_equipment, color: blue, rooms: [bedroom, living_room], profiles: [thematic, highreach], source: ithor, ithor_type: TennisRacket}
  - {name: tissue box, category: toiletries, color: white, rooms: [bedroom, bathroom, living_room], profiles: [frequency, cluttercore], source: ithor, ithor_type: TissueBox}
  - {name: toilet paper, category: toiletries, color: white, rooms: [bathroom], profiles: [room, efficient, lowreach], source: ithor, ithor_type: ToiletPaper}
  - {name: tomato, category: produce, color: red, rooms: [kitchen], profiles: [taxonomic, ladybug], source: ithor, ithor_type: Tomato}
  - {name: towel, category: linen, color: gray, rooms: [bathroom], profiles: [room, cluttercore, highreach], source: ithor, ithor_type: Towel}
  - {name: vase, category: decor, color: white, rooms: [living_room, bedroom], profiles: [cluttercore, thematic, highreach], source: ithor, ithor_type: Vase}
  - {name: watch, category: personal_accessories, color: silver, rooms: [bedroom], profiles: [frequency, exclusionist], source: ithor, ithor_type: Watch}
  - {name: watering can, category: plants_and_garden, color: green, rooms: [living_room], profiles: [thematic, ladybug, lowreach], source: ithor, ithor_type: WateringCan}
  - {name: wine bottle, category: food, color: dark green, rooms: [kitchen, living_room], profiles: [exclusionist, thematic, highreach], source: ithor, ithor_type: WineBottle}
