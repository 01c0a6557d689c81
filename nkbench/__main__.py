from nkbench.cli.app import main

main()
