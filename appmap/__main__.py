from appmap.cli import main

main()
