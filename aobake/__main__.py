from aobake.cli import main

main(prog_name="aobake")
