from apor.cli import main

main()
