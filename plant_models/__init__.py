"""Plant model builders (Exudyn and simple reference plants) used by the plant FMUs."""
