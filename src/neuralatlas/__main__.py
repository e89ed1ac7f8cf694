import sys

try:
    from neuralatlas.cli.main import main
except KeyboardInterrupt:  # Ctrl-C while importing: nothing was written
    sys.stderr.write("neuralatlas: interrupted\n")
    sys.exit(130)

sys.exit(main())
