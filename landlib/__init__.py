"""Pure logic several services share: world rasterisation, grid queries, geodesy, energy.

Nothing here touches the bus, files, clocks or threads; everything takes and returns plain
values (numpy arrays, msgspec structs).
"""
