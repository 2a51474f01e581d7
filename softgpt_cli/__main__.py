from softgpt_cli.cli import main

main()
