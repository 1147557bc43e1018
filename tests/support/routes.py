"""SUMO's own router as the reference of the route-table tests (needs a running libsumo simulation)."""

import libsumo


def sumo_route(a, b, vtype):
    """SUMO's fastest route from edge a to edge b for vehicle type ``vtype``, as a tuple of edges."""
    return tuple(libsumo.simulation.findRoute(a, b, vType=vtype).edges)


def route_cost(route, vtype):
    """A route's travel time as SUMO's router adds it up: its first edge, then each connection."""
    own = lambda e: libsumo.simulation.findRoute(e, e, vType=vtype).travelTime  # noqa: E731
    return own(route[0]) + sum(libsumo.simulation.findRoute(e, f, vType=vtype).travelTime - own(e)
                               for e, f in zip(route, route[1:]))
