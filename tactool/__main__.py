from tactool.cli import main

main()
