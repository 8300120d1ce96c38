from rig.cli import main

if __name__ == "__main__":   # not when a spawned process (the sim camera's renderers) imports it
    main()
