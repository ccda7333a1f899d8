"""Print the folder to put on PYTHONPATH so MAVProxy / mavlogdump decode the ODIN dialect."""

from odin_fc.protocol.mavlink import SITE_DIR

if __name__ == "__main__":
    print(SITE_DIR)
