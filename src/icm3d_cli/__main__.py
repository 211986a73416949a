from icm3d_cli.cli.app import main

main()
