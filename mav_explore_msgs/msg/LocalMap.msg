# A square window of the mapper's map around the robot.
uint8 UNKNOWN=0
uint8 FREE=1
uint8 OCCUPIED=2
std_msgs/Header header           # frame_id "map"
float32 resolution               # metres per cell (default 0.2)
uint32 width                     # cells along x (default 128)
uint32 height                    # cells along y (default 128)
float32 max_distance             # ESDF truncation in metres: esdf values lie in [-max_distance, +max_distance] (default 2.0)
geometry_msgs/Point origin       # world position of the corner of cell (0, 0)
float32[] esdf                   # row-major (row = y, column = x), signed distance in metres, + outside obstacles
uint8[] occupancy                # row-major, UNKNOWN / FREE / OCCUPIED
